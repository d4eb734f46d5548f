"""``mjxcath-train`` from a checkout (``python scripts/train_mjx.py --help``): the logic is ``mjxcath.cli.train``."""

from mjxcath.cli.train import main

if __name__ == "__main__":
    raise SystemExit(main())
