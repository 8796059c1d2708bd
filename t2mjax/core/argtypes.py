"""argparse `type=` functions shared by the command line and the trainers' own parsers (no heavy imports).

Also the one error tail of every command's main(): a user error is one line on stderr and exit status 1.
"""

import argparse
import math
import os
import pathlib
import sys


def positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value}")
    return value


def seed_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, 2**32), got {text!r}") from None
    if not 0 <= value < 2 ** 32:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, 2**32), got {value}")
    return value


def port_int(text):
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be an integer in [1, 65535], got {text!r}")
    return value


def non_negative_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {value}")
    return value


def host_port(text):
    """HOST:PORT (a name, an IPv4 address or a [bracketed] IPv6 address), returned as given."""
    host, colon, port = text.rpartition(":")
    if not colon or not host.strip("[]"):
        raise argparse.ArgumentTypeError(f"must be HOST:PORT, got {text!r}")
    port_int(port)
    return text


def positive_float(text):
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def non_negative_float(text):
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}")
    return value


def probability(text):
    value = non_negative_float(text)
    if value > 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text!r}")
    return value


def fraction(text):
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be a number in [0, 1), got {text!r}")
    return value


def caption_text(text):
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return text


def suffix(wanted):
    """A type accepting file names that end in `wanted` (e.g. ".npz")."""
    def check(text):
        if pathlib.Path(text).suffix.lower() != wanted:
            raise argparse.ArgumentTypeError(f"must be a {wanted} file name, got {text!r}")
        return text
    return check


def existing_file(text):
    if not os.path.isfile(text):
        raise argparse.ArgumentTypeError(f"no such file: {text!r}")
    return text


def existing_dir(text):
    if not os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"no such directory: {text!r}")
    return text


def existing_path(text):
    if not os.path.exists(text):
        raise argparse.ArgumentTypeError(f"no such file or directory: {text!r}")
    return text


# Bad input, a missing file or one in the way: the user can fix these, so they get a message, not a traceback.
USER_ERRORS = (ValueError, FileNotFoundError, FileExistsError)


def exit_status(run, prefix="error"):
    """0 after run(); for a user error (USER_ERRORS), "PREFIX: ERROR" on stderr and 1."""
    try:
        run()
    except USER_ERRORS as error:
        print(f"{prefix}: {error}", file=sys.stderr)
        return 1
    return 0
