"""``python scripts/train_bc.py --help``: the logic is ``mjxcath.cli.bc``."""

from mjxcath.cli.bc import main

if __name__ == "__main__":
    raise SystemExit(main())
