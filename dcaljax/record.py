"""`python -m dcaljax.record`: one run written as a log (the command line lives in dcaljax.cli.record)."""

if __name__ == "__main__":
    import sys

    from dcaljax.cli.record import main

    sys.exit(main())
