"""The assistant with a real (tiny, barely trained) model on the simulated crane, and the CLI.

A tiny network (16x16 frames, c = 3, L = 4) is initialised and saved the way
``sats train`` saves it (``config.json`` + an orbax step folder), so that the
tests restore it with ``load_predictor`` and run the whole loop on a
``SimRobot``.  What an untrained model suggests is arbitrary, so the checks
are about the loop (every command counted once, tasks finished, one trace),
not its CAR; ``test_assist.py`` checks the CAR with known transitions.
"""

from __future__ import annotations

import json
import re
import stat

import chex
import jax
import numpy as np
import pytest

from sats_jax.assist import assistant as AS
from sats_jax import cli  # the sats command (assist registers demo, suggest, evaluate on it)
from sats_jax import fileio
from sats_jax.assist import demo
from sats_jax.assist import mission as M
from sats_jax.assist import operators as O
from sats_jax.assist import predictor as PR
from sats_jax.assist.sim_robot import SimObservation, SimRobot, SimRobotConfig
from sats_jax.model import configs as C
from sats_jax.model import checkpoints as ckpt
from sats_jax.model import train as T
from sats_jax.robot import interface as I

TINY = C.get_config("small", image_size=16, c=3, L=4, conv_features=8, mlp_features=32, visual_features=16,
                    lstm_layers=2, lstm_features=32, batch_size=8, log_every=1, eval_every=1000,
                    checkpoint_every=1000)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
  workdir = tmp_path_factory.mktemp("tiny_run")
  state = T.init_state(TINY, jax.random.key(0), T.make_mesh())
  ckpt.write_config(workdir, TINY)
  mngr = ckpt.manager(workdir)
  assert ckpt.save(mngr, 2, state, TINY)
  mngr.close()
  return workdir


@pytest.fixture(scope="module")
def robot():
  return SimRobot(SimRobotConfig(scene="gm", image_size=16))


def test_sim_robot_is_a_robot(robot):
  assert isinstance(robot, I.Robot) and robot.dof == 4
  obs = robot.reset()
  assert isinstance(obs, SimObservation) and obs.frame.shape == (16, 16, 3) and obs.frame.dtype == np.uint8
  assert obs.seg.shape == (16, 16) and (obs.seg == 2).any()
  step = robot.act(4, 1.0)                             # R: the carriage moves 2.5 cm right
  assert step.action == 4 and not step.noop and step.observation.state.x == pytest.approx(obs.state.x + 0.025)
  assert robot.act(5).noop                              # D holding nothing
  with pytest.raises(ValueError):
    robot.act(4, tau=2.0)
  with pytest.raises(ValueError):
    robot.act(9)
  real = SimRobot(SimRobotConfig(scene="real", image_size=16, background="b"))
  real.reset()
  with pytest.raises(I.UnsupportedActionError):
    real.act(6)                                         # P on the 3-DoF crane
  real.close()
  with pytest.raises(I.RobotError):
    real.observe()


def test_loop_with_a_restored_model_counts_every_command_once(checkpoint, robot, monkeypatch):
  predictor = PR.load_predictor(checkpoint)
  assert (predictor.context, predictor.horizon, predictor.image_size) == (3, 4, (16, 16))
  assistant = AS.Assistant([robot], predictor, eager=True)
  tasks = O.mission_tasks("gm", 2, seed=3)
  with monkeypatch.context() as patch:   # one trace (the first) for the whole mission: a second one fails
    patch.setattr(predictor._forward, "_jitted", jax.jit(chex.assert_max_traces(predictor._forward.fn, n=1)))
    result = M.run_mission(assistant, O.SimulatedOperator(O.operator_config("visual", match_steps=1)), [tasks])
  executed = len(assistant.events)
  assert result.manual.sum() + result.autonomous.sum() == executed
  assert executed == sum(len(t.actions) for t in tasks) + result.wrong_autonomous + result.undo_commands
  assert result.tasks_completed == 2 and result.looks > 0
  shown = assistant.suggestions(0) or None
  assert shown is None or shown.images.shape[-2:] == (16, 16)
  step = PR.load_predictor(checkpoint / "checkpoints" / "2")   # a step folder works too
  frames = np.zeros((2, 3, 16, 16, 3), np.uint8)
  out = step.predict(frames, np.zeros((2, 3), np.int32), np.zeros((2, 16, 16), np.uint8))
  assert out.transitions.shape == (2, 4, 16, 16, 10, 10)
  np.testing.assert_allclose(np.asarray(out.transitions).sum(-1), 1.0, rtol=1e-5)
  np.testing.assert_allclose(np.asarray(out.action_probs).sum(-1), 1.0, rtol=1e-5)
  with pytest.raises(FileNotFoundError):
    PR.load_predictor(checkpoint / "nowhere")


def test_cli_evaluate_car_and_demo(checkpoint, tmp_path, capsys):
  out_json = tmp_path / "car.json"
  rc = cli.main(["evaluate", "car", "--checkpoint", str(checkpoint), "--dataset", "gm", "--episodes", "1",
                 "--seed", "1", "--json", str(out_json)])
  assert rc == 0
  record = json.loads(out_json.read_text())
  for key in ("car", "car_per_action", "manual_commands", "autonomous_commands", "episodes", "seed", "operators",
              "dataset", "command", "git_commit", "device_kind", "date"):
    assert key in record
  assert record["operators"] == "simulated" and record["episodes"] == 1 and record["seed"] == 1
  assert set(record["car_per_action"]) == set("GFBLRDPN")
  assert "| G | F |" in capsys.readouterr().out
  assert cli.main(["evaluate", "car", "--checkpoint", str(checkpoint), "--dataset", "xx"]) == 2
  assert "sats evaluate: error: unknown --dataset" in capsys.readouterr().err

  out = tmp_path / "demo"
  rc = cli.main(["demo", "--checkpoint", str(checkpoint), "--out", str(out), "--tasks", "1"])
  assert rc == 0
  record = json.loads((out / demo.MARKER).read_text())
  assert record["operators"] == "simulated" and len(record["tasks"]) == 1
  # The model it used, not the unused recipe of the demo's own: this checkpoint's id, config and horizon.
  assert record["model"] == {"source": "checkpoint", "id": checkpoint.name, "info": None,
                             "config": json.loads((checkpoint / "config.json").read_text())}
  assert record["horizon"] == record["model"]["config"]["model"]["L"] == TINY.model.L and "config" not in record
  assert record["mission"] == {"tasks": 1, "seed": 0, "fps": demo.DemoConfig().fps}
  umask = fileio.umask()
  for name in (demo.MARKER, "mission.mp4", "log.txt"):
    assert stat.S_IMODE((out / name).stat().st_mode) == 0o666 & ~umask, name
  assert stat.S_IMODE(out.stat().st_mode) == 0o777 & ~umask
  assert (out / "mission.mp4").stat().st_size > 1000 and (out / "log.txt").is_file()
  assert list((out / "suggestions").glob("*.png"))
  printed = capsys.readouterr().out
  assert "CAR" in printed
  # every accepted suggestion is logged as its hand-over: "accept #1 for 2 steps: P 0.93 that all 2 are yours"
  accepted = [line for line in (out / "log.txt").read_text().splitlines() if "  accepted  " in line]
  assert len(accepted) == record["accepted"]
  assert all(re.search(r"accepted     (accept #\d for \d+ steps?: P \d\.\d\d that (it is|all \d+ are) yours"
                       r"|#\d: no step reaches P 0\.9) \(whole p=\d\.\d{3}\)", line) for line in accepted), accepted
  assert cli.main(["demo", "--checkpoint", str(checkpoint), "--out", str(out), "--tasks", "1"]) == 0  # replaces a demo
  other = tmp_path / "other"
  other.mkdir()
  (other / "keep.txt").write_text("x")
  assert cli.main(["demo", "--checkpoint", str(checkpoint), "--out", str(other)]) == 2
  assert (other / "keep.txt").read_text() == "x"


def test_cli_suggest_writes_json_and_png(checkpoint, tmp_path, capsys):

  from sats_jax.data import generate as G                   # pylint: disable=g-import-not-at-top
  data = tmp_path / "data"
  G.generate(G.GenerateConfig(dataset="real", instances=1, backend="cpu", image_size=16), data, progress=False)
  out = tmp_path / "sg"
  args = ["suggest", "--checkpoint", str(checkpoint), "--data", str(data), "--episode", "0", "--out", str(out)]
  assert cli.main(args + ["--t", "5"]) == 0
  payload = json.loads((out / "suggestions.json").read_text())
  assert len(payload["probs"]) == 5 and np.array(payload["actions"]).shape == (5, TINY.model.L)
  assert np.array(payload["images"]).shape == (5, TINY.model.L, 16, 16)
  assert payload["probs"] == sorted(payload["probs"], reverse=True)
  assert payload["ground_truth_actions"] and (out / "suggestions.png").stat().st_size > 0
  # P(first m right) per row and step, shown and raw (0 past a row's executable actions), and each row's n*
  steps, raw = np.array(payload["step_probs"]), np.array(payload["step_probs_raw"])
  assert steps.shape == raw.shape == (5, TINY.model.L) and (np.diff(steps, axis=1) <= 1e-12).all()
  assert payload["confidence"] == 0.9 and len(payload["accept_steps"]) == 5
  for row, n in enumerate(payload["accept_steps"]):
    assert n == int(((steps[row] >= 0.9) & (steps[row] > 0)).sum())
  assert all(h is None or h.startswith((f"accept #{i + 1} for", f"#{i + 1}: no step"))
             for i, h in enumerate(payload["handover"]))
  assert "->" in capsys.readouterr().out                                    # the hand-over of each row printed
  assert cli.main(args[:-2] + ["--out", str(tmp_path / "cold"), "--t", "0"]) == 0   # min_context 0: a cold start
  cold = json.loads((tmp_path / "cold" / "suggestions.json").read_text())
  assert cold["t"] == 0 and cold["ground_truth_actions"].startswith("G") and cold["fork_at"] == "segment"
  capsys.readouterr()
  assert cli.main(args[:-2] + ["--out", str(tmp_path / "bad"), "--t", "100000"]) == 2   # past the episode's end
  assert "--t must be in [0, " in capsys.readouterr().err and not (tmp_path / "bad").exists()
