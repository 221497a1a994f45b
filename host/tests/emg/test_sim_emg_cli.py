"""`alfs sim-emg` refuses empty labels (review 35525ed, finding 23: `--channels ""` ran with the default
six channels and printed `SIM-EMG DONE samples=37641`)."""
import pytest

from alfs.cli import main


@pytest.mark.parametrize("argv, flag", [(["--channels", ""], "--channels"), (["--channels", "AD,,PD"], "--channels"),
                                        (["--channels", "AD,AD"], "--channels"), (["--name", " "], "--name"),
                                        (["--source-id", ""], "--source-id")])
def test_empty_or_repeated_labels_are_refused(argv, flag, capsys):
    assert main(["sim-emg", *argv, "--duration-s", "0.1"]) == 2
    err = capsys.readouterr().err
    assert f"alfs sim-emg: error: {flag}: expected" in err and "SIM-EMG" not in err
