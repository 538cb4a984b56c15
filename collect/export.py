"""python collect/export.py DIR --to minari|npz [--dataset-id ID | --file F.npz]
   python collect/export.py DIR --from minari|npz (--dataset-id ID | --file F.npz) [--task T]

Exchange a data set with Minari or an OGBench-style .npz (logic: collect/exchange.py; format: docs/DATASET.md)."""
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: import the repo's packages (works without pip install -e)
    _root = str(Path(__file__).resolve().parents[1])
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
    sys.path.insert(0, _root)


def main(argv=None) -> str:
    import tyro

    import sim
    from collect.dataset import DatasetError
    from collect.exchange import ExchangeConfig, ExchangeError, run
    from sim.optional import MissingExtraError

    cfg = tyro.cli(ExchangeConfig, args=argv)
    try:
        report = run(cfg)
    except (ExchangeError, DatasetError, MissingExtraError, sim.UnknownTaskError) as e:
        raise SystemExit(f"error: {e}")
    print(report)
    return report


if __name__ == "__main__":
    main()
