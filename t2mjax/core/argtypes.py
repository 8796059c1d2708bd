"""argparse `type=` functions shared by the command line and the trainers' own parsers (no heavy imports).

Also the one error tail of every command's main(): a user error is one line on stderr and exit status 1.
"""

import argparse
import math
import os
import pathlib
import sys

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


def number_type(parse, accepts, rule, echo_value=False):
    """An argparse type: `parse(text)` (int or float) must succeed and `accepts` the value, else the error says
    "must be RULE, got TEXT" (with echo_value, the parsed value instead of the text when only the range fails)."""
    def check(text):
        try:
            value = parse(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {rule}, got {text!r}") from None
        if not accepts(value):
            raise argparse.ArgumentTypeError(f"must be {rule}, got {value if echo_value else repr(text)}")
        return value
    return check


positive_int = number_type(int, lambda value: value >= 1, "an integer >= 1", echo_value=True)
seed_int = number_type(int, lambda value: 0 <= value < 2 ** 32, "an integer in [0, 2**32)", echo_value=True)
port_int = number_type(int, lambda value: 1 <= value <= 65535, "an integer in [1, 65535]")
non_negative_int = number_type(int, lambda value: value >= 0, "an integer >= 0")
positive_float = number_type(float, lambda value: math.isfinite(value) and value > 0, "a finite number > 0")
non_negative_float = number_type(float, lambda value: value >= 0, "a number >= 0")
fraction = number_type(float, lambda value: 0.0 <= value < 1.0, "a number in [0, 1)")


def probability(text):
    value = non_negative_float(text)
    if value > 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text!r}")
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
