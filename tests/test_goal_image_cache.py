"""The run's goal-image cache (eval.evaluation.cached_goal_images / keep_goal_images): the rope's goals cost a
world rebuild and a replay to draw, so an evaluation keeps them; only images whose sha256 is the episode's
goal_image_sha256 are kept or read back, and an unreadable cache is named and ignored."""
from types import SimpleNamespace

import numpy as np

from eval.episodes import Episode, EpisodeSet, image_sha256
from eval.evaluation import cached_goal_images, keep_goal_images


def _set(images):
    eps = [Episode(id=i, start={}, goal_state=[0.0], goal_spec={}, optimal=1.0, budget=3,
                   goal_image_sha256=image_sha256(img), start_distance=0.1) for i, img in enumerate(images)]
    return EpisodeSet(task="rope-far", version=1, seed=0, episodes=eps, protocol={}, kind="dev")


def test_goal_images_round_trip_and_a_wrong_image_is_never_kept(tmp_path, capsys):
    rng = np.random.default_rng(0)
    imgs = [rng.integers(0, 256, (8, 8, 3), dtype=np.uint8) for _ in range(3)]
    es, models = _set(imgs), SimpleNamespace(run_dir=tmp_path)
    assert cached_goal_images(models, es) == {}
    wrong = imgs[2].copy()
    wrong[0, 0, 0] ^= 1
    keep_goal_images(models, es, {0: imgs[0], 1: imgs[1], 2: wrong}, had=0)
    got = cached_goal_images(models, es)
    assert sorted(got) == [0, 1] and all(np.array_equal(got[i], imgs[i]) for i in got)
    # another episode set (its fingerprint differs) does not read these images
    assert cached_goal_images(models, _set(imgs[:2])) == {}
    # without a run folder nothing is kept
    keep_goal_images(SimpleNamespace(run_dir=None), es, {0: imgs[0]}, had=0)
    assert cached_goal_images(SimpleNamespace(run_dir=None), es) == {}
    # a corrupt cache is named and ignored
    p = next((tmp_path / "eval_cache").glob("goal_images-rope-far-dev-*.npz"))
    p.write_bytes(b"not an npz")
    assert cached_goal_images(models, es) == {}
    assert str(p) in capsys.readouterr().out
