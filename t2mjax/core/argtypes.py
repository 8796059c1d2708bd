"""argparse `type=` functions shared by the command line and the trainers' own parsers (no heavy imports).

Also the one error tail of every command's main(): a user error is one line on stderr and exit status 1.
"""

import argparse
import math
import os
import pathlib
import sys


def _int_within(text, rule, within):
    """An integer that `within(value)` accepts; the message quotes the text when it is no integer at all."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {rule}, got {text!r}") from None
    if not within(value):
        raise argparse.ArgumentTypeError(f"must be {rule}, got {value}")
    return value


def _number_within(text, parse, rule, within):
    """parse(text) when it parses and `within` accepts it; the message always quotes the text as given."""
    try:
        value = parse(text)
    except ValueError:
        value = None
    if value is None or not within(value):
        raise argparse.ArgumentTypeError(f"must be {rule}, got {text!r}")
    return value


def positive_int(text):
    return _int_within(text, "an integer >= 1", lambda value: value >= 1)


def seed_int(text):
    return _int_within(text, "an integer in [0, 2**32)", lambda value: 0 <= value < 2 ** 32)


def port_int(text):
    return _number_within(text, int, "an integer in [1, 65535]", lambda value: 1 <= value <= 65535)


def non_negative_int(text):
    return _int_within(text, "an integer >= 0", lambda value: value >= 0)


def host_port(text):
    """HOST:PORT (a name, an IPv4 address or a [bracketed] IPv6 address), returned as given."""
    host, colon, port = text.rpartition(":")
    if not colon or not host.strip("[]"):
        raise argparse.ArgumentTypeError(f"must be HOST:PORT, got {text!r}")
    port_int(port)
    return text


def positive_float(text):
    return _number_within(text, float, "a finite number > 0", lambda value: math.isfinite(value) and value > 0)


def non_negative_float(text):
    return _number_within(text, float, "a number >= 0", lambda value: value >= 0)


def probability(text):
    value = non_negative_float(text)
    if value > 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text!r}")
    return value


def fraction(text):
    return _number_within(text, float, "a number in [0, 1)", lambda value: 0.0 <= value < 1.0)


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
