"""The rope's heatmap inverse model (eval/pick_place_model.py): coordinate maps, the symmetries used for
augmentation, decoding, and that it learns to localise a pick and a place from image pairs."""
import numpy as np
import pytest
import torch

from eval.inverse_model import InverseModel
from eval.pick_place_model import PickPlaceModel, d4_transform
from sim.rope import PLACE_BOUND, VIEW_HALF, table_to_pixel

LOW = np.array([-0.25, -0.25, -PLACE_BOUND, -PLACE_BOUND])
HIGH = -LOW


def _dot_images(rc_cells, size, res):
    """(B, size, size, 3) uint8 images with a white 2x2-cell square at each continuous (row, col)."""
    k = size // res
    img = np.zeros((len(rc_cells), size, size, 3), np.uint8)
    for b, (r, c) in enumerate(rc_cells):
        r0, c0 = int(r * k) - k, int(c * k) - k
        img[b, max(r0, 0):r0 + 2 * k, max(c0, 0):c0 + 2 * k] = 255
    return img


def test_cell_mapping_matches_the_simulator_camera():
    m = PickPlaceModel((64, 64, 3), LOW, HIGH, VIEW_HALF, res=32)
    xy = np.random.default_rng(0).uniform(-0.25, 0.25, (50, 2))
    np.testing.assert_allclose(m.to_cells(xy), table_to_pixel(xy, 32), atol=1e-12)
    np.testing.assert_allclose(m.to_table(m.to_cells(xy)), xy, atol=1e-12)


@pytest.mark.parametrize("t", range(8))
def test_symmetries_move_points_with_the_image(t):
    """Each of the 8 transforms carries a mark drawn at a point to the transformed point."""
    res = 16
    rc = np.array([[[3.5, 10.5], [12.5, 5.5]]])  # pick, place (cell centres)
    a = torch.zeros(1, 1, res, res)
    b = torch.zeros(1, 1, res, res)
    a[0, 0, 3, 10] = 1
    b[0, 0, 12, 5] = 1
    a2, b2, rc2 = d4_transform(a, b, rc, t % 4, t >= 4, res)
    for img, p in ((a2, rc2[0, 0]), (b2, rc2[0, 1])):
        r, c = np.unravel_index(int(img[0, 0].argmax()), (res, res))
        assert (r + 0.5, c + 0.5) == tuple(p), (t, r, c, p)


def test_decode_one_hot_gives_the_cell_centre_and_predict_stays_in_bounds():
    m = PickPlaceModel((32, 32, 3), LOW, HIGH, VIEW_HALF, res=16)
    logits = torch.full((1, 2, 16, 16), -30.0)
    logits[0, 0, 4, 9] = 30.0
    logits[0, 1, 15, 0] = 30.0
    np.testing.assert_allclose(m.decode(logits)[0], [[4.5, 9.5], [15.5, 0.5]], atol=1e-4)
    act = m.predict(np.zeros((3, 32, 32, 3), np.uint8), np.zeros((3, 32, 32, 3), np.uint8))
    assert act.shape == (3, 4) and (act >= LOW - 1e-9).all() and (act <= HIGH + 1e-9).all()


def _d4_images(x: np.ndarray, k: int, flip: bool) -> np.ndarray:
    """`d4_transform` on (B, H, W, 3) images."""
    x = x[:, :, ::-1] if flip else x
    return np.ascontiguousarray(np.rot90(x, k, axes=(1, 2)))


def test_test_time_augmentation_makes_the_prediction_equivariant():
    """With `tta` a turned or mirrored pair gives the turned or mirrored action (to float precision), for
    all 8 symmetries; an untrained net alone is far from that (it is what the averaging adds)."""
    torch.manual_seed(0)
    size, res = 32, 16
    m = PickPlaceModel((size, size, 3), LOW, HIGH, VIEW_HALF, res=res, width=8)
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (4, size, size, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (4, size, size, 3), dtype=np.uint8)
    worst = {}
    for tta in (False, True):
        m.tta = tta
        rc = m.to_cells(m.predict(a, b).reshape(-1, 2, 2))
        err = []
        for t in range(1, 8):
            k, flip = t % 4, t >= 4
            want = m.to_table(d4_transform(torch.zeros(1, 1, 2, 2), torch.zeros(1, 1, 2, 2), rc, k, flip, res)[2]).reshape(-1, 4)
            got = m.predict(_d4_images(a, k, flip), _d4_images(b, k, flip))
            err.append(np.abs(got - want).max())
        worst[tta] = max(err)
    assert worst[True] < 1e-4 and worst[False] > 0.02, worst


def test_learns_to_localise_pick_and_place(tmp_path):
    """Images with a mark at the pick (current) and at the place (target): after 150 steps the
    predicted points are within 1 cell (median), against ~4 cells for the best constant; save/load (through
    the servo's loader) keeps the predictions."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    size, res = 32, 16
    m = PickPlaceModel((size, size, 3), LOW, HIGH, VIEW_HALF, res=res, width=8)

    def batch(n):
        act = np.concatenate([rng.uniform(-0.2, 0.2, (n, 2)), rng.uniform(-0.14, 0.14, (n, 2))], 1)
        rc = m.to_cells(act.reshape(-1, 2, 2))
        return _dot_images(rc[:, 0], size, res), _dot_images(rc[:, 1], size, res), act

    opt = torch.optim.Adam(m.parameters(), 3e-3)
    m.train()
    for _ in range(150):
        a, b, y = batch(32)
        loss = m.loss(a, b, y, rng)
        opt.zero_grad()
        loss.backward()
        opt.step()
    a, b, y = batch(200)
    pred = m.predict(a, b)
    cell = 2 * VIEW_HALF / res
    err = np.linalg.norm((pred - y).reshape(-1, 2, 2), axis=-1) / cell
    const = np.linalg.norm((y - y.mean(0)).reshape(-1, 2, 2), axis=-1) / cell
    assert np.median(err) < 1.0 and np.median(const) > 3, (np.median(err), np.median(const))  # measured 0.4, 4.0
    m.save(tmp_path / "inv.pt")
    m2 = InverseModel.load(tmp_path / "inv.pt", "cpu")
    assert isinstance(m2, PickPlaceModel)
    np.testing.assert_allclose(m2.predict(a, b), pred, atol=1e-6)


def test_unreadable_model_file_names_it(tmp_path):
    bad = tmp_path / "inverse_model.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="inverse_model.pt"):
        InverseModel.load(bad)


def test_test_time_augmentation_enters_the_protocol_only_when_on_and_is_refused_where_it_cannot_apply(tmp_path):
    import pytest

    from eval.closed_loop import check_inputs
    from eval.config import ClosedLoopConfig
    from eval.jobs import agent_key, agent_settings, settings_label
    from eval.servos import make_servo
    assert "servo_tta" not in agent_settings(ClosedLoopConfig(task="rope-far"))  # off: earlier hashes hold
    on = agent_settings(ClosedLoopConfig(task="rope-far", servo_tta=True))
    assert on["servo_tta"] is True and settings_label("default", on) == "servo_tta=True"
    assert agent_key(ClosedLoopConfig(task="rope-far", servo_tta=True)) != agent_key(ClosedLoopConfig(task="rope-far"))
    with pytest.raises(SystemExit, match="--servo-tta applies to the pick-and-place heatmap servo only"):
        check_inputs(ClosedLoopConfig(task="pointmaze-medium", servo_tta=True))
    m = PickPlaceModel((32, 32, 3), LOW, HIGH, VIEW_HALF, res=16, width=8)
    m.save(tmp_path / "inv.pt")
    assert make_servo("learned", tmp_path / "inv.pt", "cpu", tta=True).model.tta
    assert not make_servo("learned", tmp_path / "inv.pt", "cpu").model.tta
    reg = InverseModel((32, 32, 3), LOW, HIGH)
    reg.save(tmp_path / "reg.pt")
    with pytest.raises(ValueError, match="reg.pt: test-time augmentation"):
        make_servo("learned", tmp_path / "reg.pt", "cpu", tta=True)


def test_the_tta_bench_refuses_a_model_without_maps_naming_it(tmp_path, monkeypatch):
    import importlib.util
    import sys
    from pathlib import Path

    import pytest
    spec = importlib.util.spec_from_file_location("servo_tta", Path(__file__).parents[1] / "bench" / "servo_tta.py")
    bench = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "servo_tta", bench)  # its dataclass looks its module up
    spec.loader.exec_module(bench)
    reg = InverseModel((32, 32, 3), LOW, HIGH)
    reg.save(tmp_path / "reg.pt")
    with pytest.raises(SystemExit, match="reg.pt: not a heatmap pick-and-place model"):
        bench.main(["--data", str(tmp_path), "--inverse-model", str(tmp_path / "reg.pt"), "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="missing.pt: no inverse model file"):
        bench.main(["--inverse-model", str(tmp_path / "missing.pt"), "--out", str(tmp_path)])


def test_the_tta_bench_names_a_corrupt_table_and_a_data_set_it_cannot_open(tmp_path, monkeypatch):
    """A corrupt servo_tta.json is an error naming it, before any prediction; a data folder that is no data
    set is an error naming the folder (not a traceback); the corrupt table is left as it was."""
    import importlib.util
    import sys
    from pathlib import Path

    spec = importlib.util.spec_from_file_location("servo_tta", Path(__file__).parents[1] / "bench" / "servo_tta.py")
    bench = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "servo_tta", bench)
    spec.loader.exec_module(bench)
    m = PickPlaceModel((32, 32, 3), LOW, HIGH, VIEW_HALF, res=16)
    m.info = {"k_max": 1, "target": "first", "config": {"seed": 0, "val_pairs": 8, "threads": 1}}
    m.save(tmp_path / "hm.pt")
    args = ["--inverse-model", str(tmp_path / "hm.pt"), "--out", str(tmp_path / "out")]
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "servo_tta.json").write_text("{not json")
    with pytest.raises(SystemExit, match=r"servo_tta.json: unreadable"):
        bench.main(["--data", str(tmp_path / "nodata")] + args)
    assert (tmp_path / "out" / "servo_tta.json").read_text() == "{not json"
    (tmp_path / "out" / "servo_tta.json").unlink()
    (tmp_path / "nodata").mkdir()
    with pytest.raises(SystemExit, match=r"nodata"):
        bench.main(["--data", str(tmp_path / "nodata")] + args)


@pytest.mark.parametrize("t", range(8))
def test_maps_back_undoes_each_image_symmetry(t):
    """`d4_maps_back` is the inverse of `d4_images` for each of the 8 symmetries, and no two symmetries
    give the same image of an asymmetric pattern."""
    from eval.pick_place_model import d4_images, d4_maps_back
    x = torch.arange(2 * 3 * 5 * 5, dtype=torch.float32).view(2, 3, 5, 5)
    assert torch.equal(d4_maps_back(d4_images(x, t % 4, t >= 4), t % 4, t >= 4), x)
    others = [d4_images(x, u % 4, u >= 4) for u in range(8) if u != t]
    assert not any(torch.equal(d4_images(x, t % 4, t >= 4), o) for o in others)
