"""Every launcher of experiments/ (each top-level script, new ones included): help and a
default for every flag, hyphenated flags, no reST markup in --help, and a bad flag, value or
file answered in one line with exit status 2, leaving no output directory behind."""

from __future__ import annotations

import argparse
import importlib
import json
import os
import pathlib
import re
import subprocess
import sys

import pytest

from ecl_jax import cli

EXPERIMENTS = pathlib.Path(__file__).resolve().parents[1] / "experiments"
LAUNCHERS = sorted(p.stem for p in EXPERIMENTS.glob("*.py"))
REST_MARKUP = re.compile(r"``|:(func|data|class|meth|mod|attr|ref):")


@pytest.mark.parametrize("name", LAUNCHERS)
def test_every_flag_has_help_and_a_hyphenated_name(name):
    module = importlib.import_module(name)        # tests/conftest.py puts experiments/ on the path
    assert "sys.exit(cli.run(main))" in (EXPERIMENTS / f"{name}.py").read_text(), \
        f"{name}.py: end with sys.exit(cli.run(main)) so that errors are one line"
    parser = module.build_parser()
    assert isinstance(parser, cli.ArgumentParser), f"{name}.py: build the parser with ecl_jax.cli.parser"
    text = parser.format_help()
    assert not REST_MARKUP.search(text), f"{name}.py --help: reST markup {REST_MARKUP.search(text)[0]!r}"
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        label = "/".join(action.option_strings) or action.dest
        assert action.help, f"{name}.py {label}: no help text"
        assert all("_" not in flag for flag in action.option_strings), f"{name}.py {label}: spell it with hyphens"


def test_help_shows_the_defaults():
    import eval_objectnav

    text = " ".join(eval_objectnav.build_parser().format_help().split())
    for flag, default in (("--episodes", 50), ("--res", "128x128"), ("--batch", 64), ("--max-steps", 500),
                          ("--seed", 0)):
        assert re.search(rf"{flag} \S+ .*?\(default: {default}\)", text), flag


def _fails(capsys, module, argv) -> str:
    """The one stderr line of a launcher run that must fail with status 2."""
    try:
        status = cli.run(module.main, argv)
    except SystemExit as exit_:                   # argparse's own errors
        status = exit_.code
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1, (status, err)
    assert err.startswith(f"{module.__name__}.py: error: "), err
    return err


def test_bad_flags_values_and_files_give_one_line_and_status_2(tmp_path, capsys):
    import benchmark
    import eval_objectnav
    import export_maps
    import export_params
    import import_mesh
    import make_scenes
    import plot_pretrain
    import plot_training
    import pretrain_ecl
    import probe_encoder
    import render
    import results_table
    import train_objectnav

    out = tmp_path / "new" / "out"
    missing = tmp_path / "missing"
    cases = [
        (make_scenes, [f"--out={out}", '--config={"max_rooms": 40}'], "HouseConfig.max_rooms=40"),
        (make_scenes, [f"--out={out}", "--config=[4]"], "argument --config: '[4]': must be a JSON object"),
        (render, [f"--scenes={missing}", "--pose=1,2,0", f"--out={out}"], "is not a scene directory"),
        (render, [f"--scenes={missing}", "--pose=1,2", f"--out={out}"], "expected 3 comma-separated finite numbers"),
        (eval_objectnav, ["--batch=0", f"--out={out}"], "argument --batch: '0': must be an integer >= 1"),
        (eval_objectnav, ["--res=0x64", f"--out={out}"], "height and width must be >= 1"),
        (eval_objectnav, ["--episodes=5", "--episode-ids=7", f"--out={out}"], "7 is not below --episodes=5"),
        (eval_objectnav, [f"--scenes={missing}", f"--out={out}"], "is not a scene directory"),   # after --out is made
        (results_table, [str(missing)], f"{missing}/results.json: No such file or directory"),
        (pretrain_ecl, [f"--workdir={out}", "--preset=tiny", "--config.ppo.lr=1e999"], "ppo.lr=inf: must be a number > 0"),
        (pretrain_ecl, [f"--workdir={out}", "--preset=tiny", "--config.env.height=1"], "env.height=1: must be >= 3"),
        (probe_encoder, ["--encoders=e2cl"], "--encoders item 'e2cl': must be NAME=PATH"),
        (plot_pretrain, [str(missing)], "no e2cl/ or random_walk/ run"),
        (plot_training, [str(missing)], "no metrics.jsonl (not a training run's workdir)"),
        (plot_training, [f"a={missing}", f"--out={out}/c.png"], "no metrics.jsonl"),
        (export_params, [str(missing), str(out)], "no checkpoints/ or detector/"),
        (export_params, [str(missing), str(out), "--dtype=bfloat16"], "argument --dtype: invalid choice: 'bfloat16'"),
        (export_maps, [f"--out={out}", "--map-size=0"], "argument --map-size: '0': must be an integer >= 1"),
        (import_mesh, [f"--mesh={missing}.glb", f"--out={out}"], "does not exist"),
        (benchmark, ["--suite=nope"], "argument --suite: invalid choice: 'nope'"),
        (train_objectnav, [f"--workdir={out}", "--preset=tiny", "--config.discriminator.min_agree=9"],
         "DiscriminatorConfig.min_agree=9: must be at most neighbours=8"),
        (train_objectnav, [f"--workdir={out}", "--preset=tiny", f"--explorer-run={missing}"],
         "has no checkpoints/ (a train_explorer.py workdir)"),
    ]
    for module, argv, expected in cases:
        assert expected in _fails(capsys, module, argv), (module.__name__, argv)
        assert not (tmp_path / "new").exists(), f"{module.__name__} {argv}: left an empty output directory"
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "results.json").write_text('{"agent": "fbe", "overall": {"SR"')
    assert f"{broken}/results.json: not JSON" in _fails(capsys, results_table, [str(broken)])
    (broken / "results.json").write_text(json.dumps({"agent": "fbe", "overall": {"SR": 0.5}}))
    assert "lacks per_category, overall.episodes" in _fails(capsys, results_table, [str(broken)])
    # An existing --out holding another run's files is refused (and kept) unless --overwrite.
    assert "exists and is not empty (another run's files); pass --overwrite" in _fails(
        capsys, make_scenes, [f"--out={broken}", "--num=1"])
    assert os.listdir(broken) == ["results.json"]
    with pytest.raises(ValueError, match="HouseConfig.max_rooms"):        # --debug: the traceback instead
        cli.run(make_scenes.main, [f"--out={out}", '--config={"max_rooms": 40}', "--debug"])


def test_the_script_itself_answers_in_one_line(tmp_path):
    """``python experiments/eval_objectnav.py --episodes=0``: status 2 and one line (the lines
    other libraries print while they import aside)."""
    proc = subprocess.run([sys.executable, str(EXPERIMENTS / "eval_objectnav.py"), "--episodes=0",
                           f"--out={tmp_path / 'out'}"], capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, JAX_PLATFORMS="cpu"))
    lines = [line for line in proc.stderr.splitlines() if not line.startswith("Failed to import")]
    assert proc.returncode == 2 and lines == [
        "eval_objectnav.py: error: argument --episodes: '0': must be an integer >= 1 (--help lists the flags)"]
    assert not (tmp_path / "out").exists()


def test_an_evaluation_cut_off_keeps_the_episodes_it_played(tmp_path, monkeypatch):
    """eval_objectnav.py saves results.json and episodes.npz after every batch but the last
    (``partial``: true, the episodes played and asked for), so a run killed by a call's time
    limit leaves what it played for compare.py --common. Here evaluate plays one batch of two of
    the four episodes and is then cut off; nothing is compiled."""
    import numpy as np

    import eval_objectnav

    def cut_after_one_batch(env, agent, indices, key, batch_size, on_batch=None, **_):
        played = np.asarray(indices[:batch_size])
        metrics = {k: np.full(played.size, v, np.float32) for k, v in
                   (("success", 1.0), ("spl", 0.5), ("dts", 0.0), ("path_length", 2.0), ("steps", 7.0),
                    ("collisions", 0.0), ("optimal_length", 1.0))}
        on_batch(played, metrics)
        raise KeyboardInterrupt("the call's time limit")

    monkeypatch.setattr(eval_objectnav, "evaluate", cut_after_one_batch)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        eval_objectnav.main(["--agent=random", "--episodes=4", "--batch=2", "--res=16x16", "--max-steps=8",
                             "--no-video", "--plots=0", f"--out={out}"])
    saved = json.loads((out / "results.json").read_text())
    assert (saved["partial"], saved["episodes"], saved["episodes_asked"]) == (True, 2, 4)
    assert saved["overall"]["episodes"] == 2 and saved["overall"]["SR"] == 1.0
    with np.load(out / "episodes.npz") as data:
        np.testing.assert_array_equal(data["episode"], [0, 1])
        assert data["success"].tolist() == [1.0, 1.0]
