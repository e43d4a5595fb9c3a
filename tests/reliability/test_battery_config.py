"""The second reliability battery, configuration and command line: each probe that was silently
accepted, hung or wrote outside the run folder is now a named error (one test per class)."""

from pathlib import Path

import pytest

from robustgame.cli import main
from robustgame.configuration import load_config
from robustgame.configuration.yaml_io import read_config_file
from robustgame.errors import ConfigError

CFG = "configs/arima_quick.yaml"


def test_a_key_given_twice_names_the_key_and_both_lines(tmp_path):
    path = tmp_path / "twice.yaml"
    path.write_text(Path(CFG).read_text() + "\ngame:\n  iterations: 5\n")  # a second game: section
    first = 1 + Path(CFG).read_text().splitlines().index("game:")
    with pytest.raises(ConfigError, match=rf"twice\.yaml: the key 'game' appears twice in one mapping \(line {first} "
                                          rf"and line \d+\)"):
        read_config_file(path)
    with pytest.raises(ConfigError, match="'lr' appears twice"):
        load_config(CFG, ["pgd={lr: 1.0e-3, lr: 2.0e-3}"])


@pytest.mark.parametrize("override, message", [
    ("seed=1180591620717411303424", r"seed must be an integer in \[0, 2\*\*32\)"),  # 2**70: models as seed 128's
    ("seed=-1", r"seed must be an integer in \[0, 2\*\*32\)"),
    ("checkpoint.every_s=0", "checkpoint.every_s must be positive"),
    ("evaluation.closed_loop_steps=100000", "closed_loop_steps must be between 1 and 1000"),  # used to run for hours
    ("pgd.batch_size=0", "pgd.batch_size must be positive or null"),
    ("schemes.run=[]", "schemes.run is empty"),
    ("pgd.iterations=-1", "pgd.iterations must be positive"),
])
def test_numbers_out_of_range_are_refused_when_read(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(CFG, [override])


@pytest.mark.parametrize("override", ["logger={type: csv, name: ../../../escaped}", "name=../../x", "name=a/b",
                                      "name=.hidden"])
def test_a_name_that_would_become_a_path_outside_the_folder_is_refused(override, tmp_path, capsys):
    out = tmp_path / "deep" / "er" / "run"
    assert main(["run", CFG, "--out", str(out), "--no-progress", override]) == 2
    assert "must be a plain name" in capsys.readouterr().err
    assert not (tmp_path / "escaped").exists() and not any(tmp_path.rglob("*.csv"))


@pytest.mark.parametrize("flag, message", [(["--num-cpus", "0"], "num_cpus .* must be a positive integer"),
                                           (["--alpha", "2"], r"alpha .* must be in \(0, 1\)")])
def test_sweep_settings_out_of_range_are_named_errors(flag, message, tmp_path, capsys):
    assert main(["sweep", CFG, "--seeds", "0", "--out", str(tmp_path / "s"), *flag]) == 2
    import re

    assert re.search(message, capsys.readouterr().err)


def test_an_absurd_horizon_is_a_size_error_before_anything_is_allocated(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", CFG, "--out", str(out), "--no-progress", "dataset.horizon=10000000"]) == 2
    err = capsys.readouterr().err
    assert "GiB for their arrays alone" in err and "10000000 steps" in err and "Traceback" not in err


def test_a_grid_value_out_of_range_is_named_before_the_sweep_starts(tmp_path, capsys):
    assert main(["sweep", CFG, "--seeds", "0", "--grid", "pgd.iterations=-1,5", "--out", str(tmp_path / "s")]) == 2
    assert "grid point pgd.iterations=-1, seed 0: pgd.iterations must be positive" in capsys.readouterr().err


@pytest.mark.parametrize("old, new", [("attack.norms=[sign]", "attack.members"), ("schemes.noise_std=1.0", "random.noise_std")])
def test_a_key_that_moved_says_where_it_is_now(old, new):
    with pytest.raises(ConfigError, match=rf"{old.split('=')[0]} has moved: it is now {new}"):
        load_config(CFG, [old])
