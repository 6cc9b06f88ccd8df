import io

from act3d.progress import LOG_INTERVAL_S, progress_bar


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_log_file_gets_throttled_updates_and_terminal_gets_live_ones():
    log, terminal = io.StringIO(), _Terminal()
    assert list(progress_bar(range(2000), file=log)) == list(range(2000))
    for _ in progress_bar(range(2000), file=terminal, mininterval=0, miniters=1):
        pass
    # off a terminal: the first and the final draw only (the loop takes far less than LOG_INTERVAL_S)
    assert log.getvalue().count("\r") <= 3 and "2000/2000" in log.getvalue()
    assert terminal.getvalue().count("\r") > 100


def test_log_interval_is_the_default_off_a_terminal_only():
    assert progress_bar(range(3), file=io.StringIO()).mininterval == LOG_INTERVAL_S
    assert progress_bar(range(3), file=_Terminal()).mininterval < LOG_INTERVAL_S
