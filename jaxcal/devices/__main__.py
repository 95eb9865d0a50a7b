"""``python -m jaxcal.devices simulate|record ...`` (the same as ``jaxcal simulate|record``)."""

import sys

from ._cli import record_command, simulate_command


def main(argv: list[str]) -> int:
    commands = {"simulate": simulate_command, "record": record_command}
    if not argv or argv[0] not in commands:
        print("usage: python -m jaxcal.devices simulate|record [options] (see --help of each)", file=sys.stderr)
        return 2
    return commands[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
