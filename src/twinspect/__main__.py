"""``python -m twinspect``: the command line."""

if __name__ == "__main__":
    from twinspect.cli import main

    raise SystemExit(main())
