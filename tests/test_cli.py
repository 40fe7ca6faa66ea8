import json

import pytest

from resloco.cli import main


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--payload", "-3"], "-3"),
        (["--friction", "0"], "friction"),
        (["--friction", "-0.5"], "-0.5"),
        (["--terrain", "lava"], "lava"),
        (["--push", "1,2,3"], "1,2,3"),
        (["--push", "1,0,50,0,-0.1"], "duration"),
        (["--controller", "magic"], "magic"),
        (["--estimator", "oracle"], "oracle"),
        (["--cmd", "fast"], "fast"),
        (["--duration", "-1"], "-1"),
        (["--terrain", "rough", "--terrain-height", "0.9"], "0.9"),
    ],
)
def test_bad_input_is_one_line_error(args, needle, capsys, tmp_path):
    code = main(["run", "--out", str(tmp_path / "o"), *args])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert needle in err


def test_run_writes_summary_and_plots(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["run", "--duration", "1.5", "--cmd", "0.3,0,0", "--push", "1.0,0,20,0,0.1", "--out", str(out)])
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    for key in ("controller", "success", "fall_time", "rms_vel_error", "rms_roll", "mpc_solve_ms",
                "realtime_factor"):
        assert key in s
    assert s["success"] is True
    for name in ("velocity.png", "attitude.png", "gait.png", "footholds.png", "trace.npz", "config.json"):
        assert (out / name).exists()
    assert not (out / "residual_dynamics.png").exists()  # vanilla-mpc has no residual


def test_res_dyn_run_plots_the_residual(tmp_path, capsys):
    out = tmp_path / "rd"
    assert main(["run", "--controller", "res-dyn", "--duration", "1.2", "--out", str(out)]) == 0
    assert (out / "residual_dynamics.png").exists()


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["run", "--ctl.gait.t-stance", "0"], "stance=0.0"),
        (["run", "--rd", "oracle"], "oracle"),
        (["run", "--controller", "res-dyn", "--rd", "learned", "--rd-checkpoint", "/nope.pt"], "/nope.pt"),
        (["fit-rd", "--dataset", "/no/such/dir"], "/no/such/dir"),
        (["fit-rd", "--dataset", ".", "--history", "-1"], "history"),
        (["export"], "--policy"),
        (["export", "--policy", "/nope.pt"], "/nope.pt"),
        (["eval", "--controllers", "res-all:magic"], "magic"),
        (["eval", "--controllers", "res-all:analytic:oracle"], "oracle"),
        (["eval", "--jobs", "0"], "--jobs 0"),
        (["experiment", "robustness", "--controllers", "res-all:magic"], "magic"),
        (["experiment", "robustness", "--push-sweep", "40,inf"], "inf"),
        (["experiment", "robustness", "--push-sweep", "40,-5"], "-5"),
        (["experiment", "robustness", "--heldout-variants", "-3"], "--heldout-variants -3"),
        (["train", "--ppo.critic-warmup", "-2"], "critic_warmup=-2"),
        (["train", "--ppo.schedule", "cosine"], "cosine"),
        (["train", "--curriculum.start", "1.5"], "1.5"),
        (["train", "--ppo.gamma", "1.0"], "gamma=1.0"),
        (["train", "--ppo.num-steps-per-env", "0"], "num_steps_per_env=0"),
        (["train", "--env.variant", "magic"], "magic"),
        (["train", "--workers", "3", "--env.num-envs", "2"], "workers=3"),
        (["train", "--resume"], "config.json"),
        (["run", "--payload-pos", "-0.15,0"], "-0.15,0"),
        (["bench", "gpu"], "gpu"),
        (["frobnicate"], "frobnicate"),
    ],
)
def test_new_commands_reject_bad_input_in_one_line(argv, needle, capsys, tmp_path):
    code = main([*argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert needle in err


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["run", "--friction", "inf"], "friction inf"),
        (["run", "--push", "1,1e9,0,0,0.1"], "push force"),
        (["run", "--push", "1,nan,0,0,0.1"], "1,nan,0,0,0.1"),
        (["run", "--controller", "res-all", "--policy", "{bad}"], "is not a resloco checkpoint"),
        (["run", "--controller", "res-all", "--policy", "{wrong}"], "'actor_state_dict'"),
        (["run", "--controller", "res-dyn", "--rd", "learned", "--rd-checkpoint", "{bad}"],
         "is not a resloco checkpoint"),
        (["run", "--controller", "res-all", "--policy", "{rd}"], "is a π_RD (resloco fit-rd) checkpoint; expected"),
        (["run", "--controller", "res-dyn", "--rd", "learned", "--rd-checkpoint", "{rf}"],
         "is a π_RF (resloco train) checkpoint; expected"),
        (["run", "--controller", "res-all", "--policy", "{cut}"], "is not a resloco checkpoint"),
        (["run", "--controller", "res-all", "--policy", "{newer}"], "schema 99"),
    ],
)
def test_bad_values_and_files_get_one_line_errors(argv, needle, capsys, tmp_path):
    import torch

    from resloco.residual.footstep import write_constant_policy

    (tmp_path / "bad.pt").write_text("not a checkpoint")
    torch.save({"something": 1}, tmp_path / "wrong.pt")
    rf = write_constant_policy(str(tmp_path / "rf.pt"))
    data = (tmp_path / "rf.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])  # truncated
    ck = torch.load(rf, weights_only=True)
    ck["infos"]["resloco"]["schema"] = 99
    torch.save(ck, tmp_path / "newer.pt")
    files = {k: tmp_path / f"{k}.pt" for k in ("bad", "wrong", "rf", "cut", "newer")}
    files["rd"] = "checkpoints/res_dynamics/checkpoint.pt"
    argv = [a.format(**files) for a in argv]
    code = main([*argv, "--duration", "0.05", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert needle in err


def test_an_output_that_cannot_be_written_is_a_one_line_error(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    code = main(["run", "--duration", "0.05", "--out", str(blocker / "sub")])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and str(blocker) in err


@pytest.mark.parametrize("command", ["train", "eval"])
def test_ctrl_c_is_one_line_with_the_resume_hint_for_training(command, capsys, monkeypatch, tmp_path):
    from resloco import cli

    def interrupted(a):
        raise KeyboardInterrupt

    monkeypatch.setitem(cli.COMMANDS, command, interrupted)
    code = main([command, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 130
    assert err.splitlines() == [f"resloco {command}: interrupted"
                                + (" (continue from the last checkpoint with --resume)" if command == "train" else "")]


def test_sigterm_ends_a_command_in_one_line_and_restores_the_handler(capsys, monkeypatch, tmp_path):
    import os
    import signal

    from resloco import cli

    def killed(a):
        os.kill(os.getpid(), signal.SIGTERM)
        raise AssertionError("SIGTERM did not stop the command")

    before = signal.getsignal(signal.SIGTERM)
    monkeypatch.setitem(cli.COMMANDS, "train", killed)
    code = main(["train", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 143
    assert err.splitlines() == ["resloco train: terminated (continue from the last checkpoint with --resume)"]
    assert signal.getsignal(signal.SIGTERM) is before


@pytest.mark.parametrize("error", [EOFError, BrokenPipeError, KeyboardInterrupt])
def test_a_worker_ends_quietly_when_the_main_process_is_gone(error, monkeypatch):
    from resloco.learn import workers

    class Server:
        def __init__(self, cfg):
            pass

        def first_obs(self):
            return 0

        def step(self, actions):
            return "stepped"

    class Conn:
        """The main process's end: one step command, then gone (or Ctrl-C)."""

        def __init__(self):
            self.inbox, self.sent = [("step", None)], []

        def send(self, x):
            if x == "stepped" and error is BrokenPipeError:
                raise error
            self.sent.append(x)

        def recv(self):
            if self.inbox:
                return self.inbox.pop()
            raise error

    monkeypatch.setattr(workers, "EnvServer", Server)
    conn = Conn()
    assert workers._worker(conn, None) is None
    assert conn.sent[0] == 0 and conn.sent[1:] == ([] if error is BrokenPipeError else ["stepped"])
    # any other error is not swallowed
    monkeypatch.setattr(Server, "first_obs", lambda self: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        workers._worker(Conn(), None)


class _Payload:
    """Pickles to a call that would create a marker file when unpickled."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        import pathlib

        return (pathlib.Path.touch, (pathlib.Path(self.marker),))


def test_a_checkpoint_that_runs_code_on_load_is_refused_without_running_it(capsys, tmp_path):
    import torch

    marker = tmp_path / "pwned"
    torch.save({"actor_state_dict": {}, "x": _Payload(marker)}, tmp_path / "evil.pt")
    code = main(["run", "--controller", "res-all", "--policy", str(tmp_path / "evil.pt"), "--duration", "0.05",
                 "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "not a safe one" in err, err
    assert not marker.exists()


def test_demo_runs_end_to_end_in_quick_mode(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--no-video", "--out", str(out)]) == 0
    md = (out / "table2.md").read_text()
    for name in ("vanilla-mpc", "res-dyn", "res-all"):
        assert f"| {name} |" in md
    assert (out / "fig3.png").stat().st_size > 0 and (out / "fig4.png").stat().st_size > 0
    assert "survived" in capsys.readouterr().out


def test_resume_starts_from_the_saved_config_and_flags_change_it(tmp_path):
    from dataclasses import replace

    from resloco.cli import parse
    from resloco.files import write_json
    from resloco.learn.config import TrainConfig

    c0 = TrainConfig()
    saved = replace(c0, iterations=77, env=replace(c0.env, num_envs=7, w_lin=0.25),
                    ppo=replace(c0.ppo, hidden_dims=(64, 32)))
    write_json(str(tmp_path / "config.json"), {"train": saved, "git": None, "seed": 0})
    _, a = parse(["train", "--out", str(tmp_path), "--resume"])
    assert a.config == saved
    _, b = parse(["train", "--out", str(tmp_path), "--resume", "--ppo.gamma", "0.99", "--iterations", "90"])
    assert b.config == replace(saved, iterations=90, ppo=replace(saved.ppo, gamma=0.99))
    _, fresh = parse(["train", "--out", str(tmp_path)])
    assert fresh.config == TrainConfig()  # without --resume the saved run is not read


def test_every_flag_shows_its_default(capsys):
    import pytest as _pytest

    from resloco.cli import main

    for cmd in ("run", "train", "eval", "experiment", "fit-rd", "bench", "soak", "demo", "export"):
        with _pytest.raises(SystemExit):
            from resloco.cli import parse

            parse([cmd, "--help"])
        text = capsys.readouterr().out
        flags = [ln for ln in text.splitlines() if ln.strip().strip("│").strip().startswith("--")
                 and not ln.strip().strip("│").strip().startswith("--help")]
        assert flags, cmd
        assert "(default:" in text or "(required)" in text
    assert main(["run", "--help"]) == 0
    assert "--ctl.gait.t-stance" in capsys.readouterr().out  # nested configs are reachable


def test_a_run_folder_runs_again_from_its_saved_command_line(tmp_path, capsys):
    import json

    from resloco.cli import main

    first, second = tmp_path / "a", tmp_path / "b"
    assert main(["run", "--duration", "1.2", "--cmd", "0.3,-0.1,0.2", "--payload", "2", "--out", str(first)]) == 0
    assert main(["run", "--again", str(first), "--out", str(second)]) == 0
    a, b = (json.loads((d / "summary.json").read_text()) for d in (first, second))
    assert a["rms_vel_error"] == b["rms_vel_error"] and a["distance"] == b["distance"]
    cfg = json.loads((second / "config.json").read_text())
    assert cfg["episode"]["cmd"] == [0.3, -0.1, 0.2] and cfg["episode"]["world"]["payload_mass"] == 2.0
    assert main(["run", "--again", str(tmp_path / "none")]) == 2
    assert "no config.json" in capsys.readouterr().err
