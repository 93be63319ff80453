"""Config validation (refused before anything compiles) and the CLI end to end."""

import contextlib
import io
import json
import math
import re
import shutil
import tomllib
from importlib import metadata
from pathlib import Path

import h5py
import jax
import jaxlib
import numpy as np
import pytest

import mmjax
from mmjax import validate
from mmjax.cli import main, parse_args
from mmjax.config import ConfigError, apply_overrides, from_json, to_json, to_toml
from mmjax.runtime import PROVENANCE_KEYS, VERSION

ROOT = Path(__file__).resolve().parents[1]
READY = sorted((ROOT / "sweeps").glob("*.toml"))
assert READY, f"no ready configs under {ROOT / 'sweeps'}"  # the round-trip cases below include them
OLD_FILE = ROOT / "tests" / "data" / "mmjax-0.1.0" / "file" / "mc.h5"  # a results file that `load` refuses


@pytest.mark.parametrize(
    "raw, match",
    [
        (
            {"controller": {"gain": 1.0}},
            r"controller.gain: unknown key of law 'smc'; allowed: \['allow_unstable', 'c1'",
        ),
        ({"contoller": {}}, r"contoller: unknown section; allowed:"),
        ({"controller": {"c1": "fast"}}, r"controller.c1: expected a number, got str"),
        ({"controller": {"c1": -1.0}}, r"controller.c1: must be a positive finite number"),
        (
            {"controller": {"k": [1.0, 2.0]}},
            r"controller.k: expected a number or a list of 3 numbers",
        ),
        (
            {"controller": {"switching": "smooth"}},
            r"controller.switching: 'smooth' is not allowed; allowed: \['sat', 'sign', 'tanh'\]",
        ),
        (
            {"model": {"params": {"m1": -2.0}}},
            r"model.params.m1: must be a positive finite number, got -2.0",
        ),
        (
            {"model": {"params": {"mass": 2.0}}},
            r"model.params.mass: unknown parameter of cart2link",
        ),
        ({"model": {"name": "crane"}}, r"model.name: 'crane' is not allowed"),
        ({"observer": {"L0": [1.0, -1.0, 1.0]}}, r"observer.L0\[1\]: must be a positive"),
        (
            {"simulation": {"horizon": 1.0005}},
            r"simulation.horizon: must be a whole number of steps",
        ),
        ({"simulation": {"dtype": "float16"}}, r"simulation.dtype: 'float16' is not allowed"),
        (
            {"output": {"record_every": 3}},
            r"output.record_every: must divide the number of steps 10000",
        ),
        (
            {"controller": {"h": 0.01, "c1": 1.0, "k": 1.0}},
            r"controller: the stability condition of law 'smc' fails on channel 0 .*h \(c1 \+ k\) > 1/4",
        ),
        (
            {"output": {"compare_without_observer": 1}},
            r"output.compare_without_observer: expected true or false",
        ),
    ],
)
def test_bad_config_refused_with_key_and_allowed(raw, match):
    with pytest.raises(ConfigError, match=match):
        validate(raw)


def test_overrides_and_defaults():
    cfg = validate(apply_overrides({}, ["controller.c1=8", "observer=none", "simulation.tau_max=[1e3, 1e2, 50]"]))
    assert cfg["controller"]["c1"] == [8.0] * 3
    assert cfg["observer"]["kind"] == "none"
    assert cfg["simulation"]["tau_max"] == [1e3, 1e2, 50.0]
    assert validate()["simulation"]["tau_max"] == [math.inf] * 3
    assert from_json(to_json(cfg)) == cfg
    with pytest.raises(ConfigError, match="expected section.key=value"):
        apply_overrides({}, ["controller.c1"])


def test_cli_bad_config_exits_2_with_message(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller]\nc1 = -3.0\n")
    out = tmp_path / "out"
    assert main(["simulate", "--config", str(bad), "--out", str(out)]) == 2
    assert "controller.c1: must be a positive finite number, got -3.0" in capsys.readouterr().err
    assert not out.exists()  # refused before anything ran or was written


@pytest.fixture(scope="module")
def cli_short_run(tmp_path_factory):
    """`mmjax simulate` of the paper's scenario over 0.5 s (c1 = 6): (its output folder, what it printed)."""
    folder = tmp_path_factory.mktemp("cli")
    cfg = folder / "short.toml"
    cfg.write_text('[simulation]\nhorizon = 0.5\ntransient = 0.25\n[run]\nname = "short"\n')
    out = folder / "run"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(["simulate", "--config", str(cfg), "--out", str(out), "--set", "controller.c1=6"])
    assert code == 0
    return out, printed.getvalue()


def test_cli_short_run_writes_hdf5(cli_short_run):
    out, printed = cli_short_run
    assert "tracking RMS" in printed and "compile" in printed
    with h5py.File(out / "simulate.h5", "r") as f:
        stored = json.loads(f.attrs["config"])
        assert stored["controller"]["c1"] == [6.0] * 3
        assert f.attrs["jax_version"] and f.attrs["git_commit"]
        assert {k for k in f if isinstance(f[k], h5py.Group)} == {"ndo", "none"}  # beside the dimensions
        assert f["channel"].asstr()[()].tolist() == ["x", "theta1", "theta2"]
        t = f["ndo/t"][:]
        q, q_d = f["ndo/q"][:], f["ndo/q_d"][:]
        assert t.shape == (50,) and q.shape == (50, 3)
        assert f["ndo/q"].attrs["component_units"].tolist() == ["m", "rad", "rad"]
        np.testing.assert_allclose(q_d[:, 1], np.sin(t), atol=1e-12)
        rms = np.sqrt(np.mean((q[25:] - q_d[25:]) ** 2, axis=0))
        # metric stored = metric recomputed from the (decimated) trajectory, to sampling accuracy
        np.testing.assert_allclose(f["ndo/metrics/rms_z1_late"][:], rms, rtol=0.3)
        assert f["none/metrics/rms_z1_late"][1] > 10 * f["ndo/metrics/rms_z1_late"][1]
    for name in ("fig2_tracking.png", "fig3_control.png", "fig4_disturbance.png"):
        assert (out / name).stat().st_size > 10_000


# ----------------------------------------------------------------------------- TOML out and back in


def without_none(x):
    """`x` with the None values of its tables left out, as `to_toml` writes it (TOML has no null)."""
    if isinstance(x, dict):
        return {k: without_none(v) for k, v in x.items() if v is not None}
    if isinstance(x, list):
        return [without_none(v) for v in x]
    return x


TRICKY = {
    "array of tables": {"sweep": {"axes": [{"path": "controller.c1", "values": [1.0, 2.0]}, {"name": "k"}]}},
    "strings": {"run": {"name": "a\nb", "s": 'q"\\ \t\r\b\f \x00\x1f\x7f é ☃ \u2028', "empty": ""}},
    "floats": {"f": [math.inf, -math.inf, -0.0, 1e300, 1e-5, 5e-324, 0.1, 1.0, 123456789.0, 1e16]},
    "ints and bools": {"i": [0, -1, 2**63 - 1, -(2**63)], "b": [True, False], "t": True},
    "empty": {"empty_list": [], "empty_table": {}, "nested": {"deeper": {}}},
    "inline tables in lists": {"l": [[{"a": 1, "b": {"c": [2.0]}}], [1, "s", {"t": {"u": []}}], [[]]]},
    "tables inside arrays of tables": {"a": [{"b": {"c": [{"d": 1}], "e": {}}, "x": 1}, {}, {"y": {"z": "w"}}]},
    "keys to quote": {"a b": {"c.d": {"": 1, "ü": 2, "x=y": 3, "bare-key_1": 4}}, "[x]": [{"'": '"'}]},
    "top-level values beside tables": {"top": 1, "t": {"v": 2}, "z": [1, 2]},
}
CASES = {
    **TRICKY,
    **{f"ready {p.name}": tomllib.loads(p.read_text()) for p in READY},
    "validated default": without_none(validate({})),
    **{f"validated {p.name}": without_none(validate(tomllib.loads(p.read_text()))) for p in READY},
}


@pytest.mark.parametrize("case", list(CASES), ids=str)
def test_to_toml_round_trips(case):
    x = CASES[case]
    text = to_toml(x, "a header\nof two lines, one with a \x00 control character")
    assert tomllib.loads(text) == x


def test_to_toml_nan_none_and_what_toml_cannot_hold():
    back = tomllib.loads(to_toml({"a": {"n": math.nan, "l": [math.nan], "gone": None, "kept": 1}}))
    assert math.isnan(back["a"]["n"]) and math.isnan(back["a"]["l"][0]) and set(back["a"]) == {"n", "l", "kept"}
    with pytest.raises(TypeError, match="NoneType"):
        to_toml({"l": [1, None]})  # TOML has no null in an array
    with pytest.raises(ValueError, match="64-bit"):
        to_toml({"i": 2**63})
    with pytest.raises(TypeError, match="keys are strings"):
        to_toml({"a": {1: 2}})


# ----------------------------------------------------------------------------- --version, global flags


def test_version_prints_mmjax_jax_and_jaxlib(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"mmjax {VERSION} (jax {jax.__version__}, jaxlib {jaxlib.__version__})"


def test_global_flags_before_or_after_the_command():
    for argv in (
        ["-q", "--debug", "mc", "cfg.toml"],
        ["mc", "cfg.toml", "-q", "--debug"],
        ["mc", "-q", "cfg.toml", "--debug"],
    ):
        args = parse_args(argv)
        assert (args.quiet, args.debug, args.verbose, args.plugin, args.config) == (True, True, 0, [], "cfg.toml")
    args = parse_args(["-q", "mc", "cfg.toml"])  # the value given before is not overwritten by the command's default
    assert args.quiet and not args.debug
    args = parse_args(["-v", "--plugin", "a", "report", "r.h5", "-v", "--plugin", "b"])
    assert (args.verbose, args.plugin, args.quiet) == (2, ["a", "b"], False)
    assert not any(k.endswith("_after") for k in vars(args))


def test_a_plugin_given_after_the_command_is_imported(capsys):
    assert main(["config", "--plugin", "mmjax_no_such_plugin"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mmjax: config error: --plugin mmjax_no_such_plugin: cannot import it") and "\n" not in err


def test_rare_help_lists_the_methods_and_keys(capsys):
    from mmjax.config.rare import RARE_METHODS, RARE_SCHEMA

    with pytest.raises(SystemExit):
        main(["rare", "--help"])
    out = capsys.readouterr().out
    assert "sweeps/" not in out  # a ready config goes by its name, no repository path
    method = re.search(r"^  method = \"both\" +(.+)$", out, re.M)
    assert method and method.group(1).endswith("one of: " + ", ".join(RARE_METHODS)), out
    for key, (_, default, _) in RARE_SCHEMA.items():
        assert f"  {key} = {json.dumps(default)}" in out, key


def test_simulate_prints_the_observer_ratio_of_the_pairs_it_ran():
    from mmjax.config import Config
    from mmjax.domain.catalog import ChannelInfo
    from mmjax.reports.simulation import summary_text

    def metrics(rms):
        return {
            "rms_z1_late": np.array(rms),
            "rms_obs_error_late": np.ones(3),
            "peak_tau": np.ones(3),
            "settling_time": np.array(1.0),
            "status": np.array(0),
        }

    ch = ChannelInfo(("x", "theta1", "theta2"), ("m", "rad", "rad"), ("N", "N m", "N m"))
    cfg = Config.of(validate({"controller": {"law": "pd_gravity"}}))
    text = summary_text(cfg, ch, {"ndo": metrics([1e-4, 2e-4, 1e-3]), "none": metrics([2e-3, 2e-4, 5e-4])})
    assert "tracking RMS ratio pd_gravity alone / pd_gravity + ndo per channel: 20x, 1x, 0.5x" in text
    assert "SMC" not in text
    # mc.observers without "none": simulate adds the run without the observer all the same
    cfg = Config.of(validate({"controller": {"law": "pd_gravity"}, "mc": {"observers": ["ndo"]}}))
    text = summary_text(cfg, ch, {"ndo": metrics([1e-4, 2e-4, 1e-3]), "none": metrics([2e-3, 2e-4, 5e-4])})
    assert "tracking RMS ratio pd_gravity alone / pd_gravity + ndo per channel: 20x, 1x, 0.5x" in text
    variants = {
        "mc": {
            "variants": [
                {"name": "a", "controller": {"law": "pd_gravity"}, "observer": {"kind": "none"}},
                {"name": "b", "observer": {"kind": "ndo"}},
            ]
        }
    }
    cfg = Config.of(validate(variants))  # different laws: no ratio says what the observer is worth
    assert "ratio" not in summary_text(cfg, ch, {"a": metrics([1.0] * 3), "b": metrics([1.0] * 3)})


# ----------------------------------------------------------------------------- mmjax config


def printed_config(capsys, argv) -> dict:
    assert main(["config", *argv]) == 0
    return tomllib.loads(capsys.readouterr().out)


def test_config_prints_the_resolved_default_that_reads_back_the_same(capsys):
    shown = printed_config(capsys, [])
    assert shown == without_none(validate({}))  # every default filled in
    assert validate(shown) == validate({}) == mmjax.api.resolved_config()


def test_config_of_a_toml_file_with_overrides(capsys):
    path = ROOT / "sweeps" / "sweep_c1_k.toml"
    shown = printed_config(capsys, [str(path), "--set", "controller.c1=7", "-q"])
    expected = mmjax.api.resolved_config(path, ["controller.c1=7"])
    assert expected["controller"]["c1"] == [7.0] * 3 and expected["sweep"]["axes"][0]["name"] == "c1"
    assert validate(shown) == expected


@pytest.mark.parametrize(
    "argv, code, message",
    [
        (["missing.toml"], 3, "missing.toml: "),  # its wording is the loader's
        (["missing.h5"], 3, "missing.h5: no such results file"),
        (["--set", "controller.gain=1"], 2, "controller.gain: unknown key"),
        (["--set", "controller.c1"], 2, "expected section.key=value"),
    ],
)
def test_config_bad_input_is_one_line_on_stderr(tmp_path, monkeypatch, capsys, argv, code, message):
    monkeypatch.chdir(tmp_path)
    assert main(["config", *argv]) == code
    captured = capsys.readouterr()
    assert captured.out == "" and message in captured.err and captured.err.count("\n") == 1


def test_config_of_a_results_file_round_trips(cli_short_run, capsys, tmp_path):
    path = cli_short_run[0] / "simulate.h5"
    with h5py.File(path, "r") as f:
        stored = from_json(f.attrs["config"])
    shown = printed_config(capsys, [str(path)])
    assert shown == without_none(stored) and validate(shown) == stored
    assert stored["controller"]["c1"] == [6.0] * 3 and stored["simulation"]["horizon"] == 0.5
    rerun = tmp_path / "again.toml"  # taken out of the results file, it runs as that config
    rerun.write_text(to_toml(shown))
    assert mmjax.api.resolved_config(rerun) == stored
    assert printed_config(capsys, [str(path), "--set", "run.name=again"])["run"]["name"] == "again"
    old = printed_config(capsys, [str(OLD_FILE)])  # also of a 0.1.0 file, which `load` refuses
    with h5py.File(OLD_FILE, "r") as f:
        assert old == without_none(from_json(f.attrs["config"]))


# ----------------------------------------------------------------------------- provenance


def test_provenance_records_scipy_salib_matplotlib_and_old_files_still_load(cli_short_run, tmp_path):
    new = {"scipy_version": "scipy", "salib_version": "SALib", "matplotlib_version": "matplotlib"}
    assert set(new) <= set(PROVENANCE_KEYS)
    path = cli_short_run[0] / "simulate.h5"
    shown = mmjax.load(path).provenance  # what reports show (filtered by PROVENANCE_KEYS)
    for key, dist in new.items():
        assert shown[key] == metadata.version(dist)
    old = tmp_path / "old.h5"
    shutil.copy(path, old)
    with h5py.File(old, "r+") as f:
        for key in new:
            del f.attrs[key]
    result = mmjax.load(old)
    assert not set(new) & set(result.provenance) and result.provenance["jax_version"] == jax.__version__


def test_overrides_as_a_dict_of_python_values_equal_the_strings():
    from mmjax.api import resolved_config

    given = resolved_config(None, {"controller.c1": 8, "mc.observers": ["ndo"], "observer": "none"})
    assert given == resolved_config(None, ["controller.c1=8", 'mc.observers=["ndo"]', "observer=none"])
    assert given["mc"]["observers"] == ["ndo"] and given["observer"]["kind"] == "none"
    with pytest.raises(ConfigError, match=r"overrides: expected a list .*; write \['controller.c1=8'\]"):
        resolved_config(None, "controller.c1=8")
    with pytest.raises(ConfigError, match=r"controller.c9: unknown key"):
        resolved_config(None, {"controller.c9": 1})
    with pytest.raises(ConfigError, match=r"overrides\['controller..c1'\]: expected section.key=value with a non-emp"):
        resolved_config(None, {"controller..c1": 1})
