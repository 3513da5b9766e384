"""``python -m swifttrack.data.synthetic``: see :func:`swifttrack.data.synthetic.main`."""

from swifttrack.data.synthetic._cli import main

if __name__ == "__main__":
    raise SystemExit(main())
