"""`up`'s figures step: a recording that cannot be plotted costs the figures, not the run."""

from groundstation.commands.up import _figures


def test_a_recording_that_cannot_be_plotted_leaves_an_error_and_no_figures(tmp_path):
    (tmp_path / "logs").mkdir()
    (tmp_path / "recording").mkdir()  # no manifest, no tlogs: `groundstation plot` refuses it
    figures, error = _figures(tmp_path)
    assert figures == [] and "plotting the recording failed" in error
    assert (tmp_path / "logs" / "plot.log").read_text()  # what plot said is kept
