"""The ``escooter`` command (also ``python -m escooter_cli``).

Ctrl-C is handled from here on, before the command line's imports (typer, rich, numpy),
which take a second or more: an interrupt during them exits with code 130 and a line,
not a traceback (see :mod:`escooter_cli.interrupt`).
"""

import sys


def main() -> None:
    from . import interrupt

    interrupt.install()
    try:
        from .cli import main as cli_main
    except KeyboardInterrupt:
        interrupt.acknowledge()
        sys.stderr.write("interrupted; nothing was written\n")
        sys.exit(130)
    cli_main()


if __name__ == "__main__":
    main()
