"""Command-line test helpers."""

from t2mjax import cli


def run_main(argv, capsys):
    """(exit code, stdout, stderr) of cli.main, whether it returns or argparse exits."""
    try:
        code = cli.main(argv)
    except SystemExit as exit_:
        code = exit_.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err
