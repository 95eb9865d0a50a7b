"""``python -m jaxcal.devices simulate|record|collect ...`` (as ``jaxcal
simulate|record|collect``)."""

import sys

from ._cli import collect_command, record_command, simulate_command


def main(argv: list[str]) -> int:
    commands = {"simulate": simulate_command, "record": record_command, "collect": collect_command}
    if not argv or argv[0] not in commands:
        print(
            "usage: python -m jaxcal.devices simulate|record|collect [options] (see "
            "--help of each)",
            file=sys.stderr,
        )
        return 2
    return commands[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
