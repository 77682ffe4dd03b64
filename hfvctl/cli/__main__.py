"""``python -m hfvctl.cli``."""

from hfvctl.cli.main import main

if __name__ == "__main__":
    raise SystemExit(main())
