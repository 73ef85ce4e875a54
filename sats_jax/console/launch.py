"""Putting a console together: the model, the robots (simulated or over the link), the session, the server.

``run_console`` is what ``sats console`` calls.  The model is ``--checkpoint``
(a ``sats train`` workdir or a model bundle) or the one ``sats demo`` uses
(``assist.demo.default_model``: the bundled checkpoint when the package ships
one, else the demo's own ``gm`` model, found in the cache or built there
first: a small dataset and a short training run on the CPU, with progress on
the terminal).  The robots are
``SimRobot``s on the ``gm`` scene at the model's image size, one per
``--robots``, or one ``CraneClient`` per ``--robot-link HOST:PORT`` (the
emulator or the real crane); a link's frames are resized to the model's size
(``FrameFitter``) and segmented by colour (``assist.segment``), since the wire
carries RGB only.  With ``--camera SRC`` (one per link) the frames come from a
host camera instead (``robot.camera``: cropped to the camera file's region of
interest, resized to the model's size) and are labelled with the camera file's
palette (``--camera-file``, written by ``sats camera calibrate``).  With
``--record DIR`` every finished task is appended to a dataset
(``data.recording``).
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Callable, Sequence

import cv2
import numpy as np

from sats_jax.robot import interface as I
from sats_jax.robot.emulator import is_loopback  # the one loopback rule of the package's servers


def parse_link(text: str) -> tuple[str, int]:
  """``"HOST:PORT"`` (or ``"[v6]:PORT"``) -> ``(host, port)``.

  Raises:
    ValueError: no port, or a port outside 1..65535.
  """
  host, sep, port = text.rpartition(":")
  host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
  if not sep or not host:
    raise ValueError(f"a robot link is HOST:PORT, got {text!r}")
  try:
    number = int(port)
  except ValueError:
    number = 0
  if not 1 <= number <= 65535:
    raise ValueError(f"the port of robot link {text!r} must be an integer in 1..65535")
  return host, number


class FrameFitter:
  """A ``Robot`` whose observations' frames are resized to the model's image size (area interpolation).

  A crane's camera (or the emulator's, 64x64) may not render at the model's
  size (the shipped models take 64x64, the test models 16x16); the console
  shows and predicts from what the model can take.
  """

  def __init__(self, robot, size: tuple[int, int]):
    self.robot, self.size = robot, tuple(int(v) for v in size)
    self.dof = robot.dof

  def _fit(self, obs):
    frame = obs.frame
    if frame is None or tuple(frame.shape[:2]) == self.size:
      return obs
    small = cv2.resize(np.asarray(frame, np.uint8), (self.size[1], self.size[0]), interpolation=cv2.INTER_AREA)
    return dataclasses.replace(obs, frame=small)

  def reset(self, **kwargs):
    return self._fit(self.robot.reset(**kwargs))

  def act(self, action: int, tau: float = 1.0) -> I.StepResult:
    step = self.robot.act(action, tau)
    return dataclasses.replace(step, observation=self._fit(step.observation))

  def observe(self):
    return self._fit(self.robot.observe())

  def close(self) -> None:
    self.robot.close()


def connect_links(links: Sequence[str], token: str | None = None, fetch_frames: bool = True) -> list:
  """One ``CraneClient`` per ``HOST:PORT`` (frames as RGB, unless a host camera gives them), connected.

  Raises:
    ValueError: a malformed link.
    RobotError: a crane cannot be reached (the ones already connected are closed).
  """
  from sats_jax.robot.client import CraneClient  # pylint: disable=g-import-not-at-top
  addresses = [parse_link(link) for link in links]
  clients = []
  try:
    for host, port in addresses:
      clients.append(CraneClient(host, port, token=token, fetch_frames=fetch_frames, frame_format="RGB"))
  except I.RobotError:
    for client in clients:
      client.close()
    raise
  return clients


def camera_setup(cameras: Sequence[str], links: Sequence[str], camera_file=None):
  """Checks ``--camera`` against the links; returns the camera file's ``(palette, roi)`` (None, None without one).

  Raises:
    ValueError: cameras without links, a count that does not match, or a bad camera file.
  """
  if cameras and not links:
    raise ValueError("--camera watches a real crane: give its --robot-link HOST:PORT too "
                     "(simulated robots render their own frames)")
  if cameras and len(cameras) != len(links):
    raise ValueError(f"{len(links)} robot links but {len(cameras)} --camera sources: give one camera per link")
  if camera_file is None:
    return None, None
  from sats_jax.assist.segment import load_camera_file  # pylint: disable=g-import-not-at-top
  return load_camera_file(camera_file)


def open_cameras(clients: Sequence, cameras: Sequence[str], image_size: int, roi=None) -> list:
  """Each client behind its host camera (``CameraRobot``); the cameras opened so far are closed on failure.

  Raises:
    CameraError: a camera cannot be opened.
  """
  from sats_jax.robot import camera as CAM  # pylint: disable=g-import-not-at-top
  robots = []
  try:
    for client, source in zip(clients, cameras):
      config = CAM.CameraConfig(source=source, image_size=(image_size, image_size), roi=roi)
      robots.append(CAM.CameraRobot(client, CAM.Camera(config)))
  except I.RobotError:
    for robot in robots:
      robot.camera.close()
    raise
  return robots


def make_robots(count: int, image_size: int, clients: Sequence = (), links: Sequence[str] = (), *,
                cameras: Sequence[str] = (), palette=None, roi=None):
  """The console's robots: the link's cranes (``clients``), or ``count`` simulated ones.

  Args:
    count: simulated robots (used when ``clients`` is empty).
    image_size: the model's frames (``image_size x image_size``).
    clients: connected robots of the link (``connect_links``).
    links: their ``HOST:PORT`` (for the page).
    cameras: one host camera source per client (``robot.camera``), or none.
    palette: the ``assist.segment.Palette`` of link robots (default: the scene's colours).
    roi: the cameras' region of interest.

  Returns:
    ``(robots, descriptions, segment_fn)``: ``segment_fn`` labels RGB frames
    of link robots (None for simulated ones, whose observations carry labels).
  """
  if clients:
    from sats_jax.assist.segment import palette_segmenter  # pylint: disable=g-import-not-at-top
    if cameras:
      robots = open_cameras(clients, cameras, image_size, roi)
      descriptions = [f"crane {link}, camera {source}" for link, source in zip(links, cameras)]
    else:
      robots = [FrameFitter(client, (image_size, image_size)) for client in clients]
      descriptions = [f"crane {link}" for link in links]
    scene = "gm" if all(r.dof == 4 for r in robots) else "real"
    return robots, descriptions, palette_segmenter(palette if palette is not None else scene)
  if count < 1:
    raise ValueError(f"--robots must be >= 1, got {count}")
  from sats_jax.assist.sim_robot import SimRobot, SimRobotConfig  # pylint: disable=g-import-not-at-top
  first = SimRobot(SimRobotConfig(scene="gm", image_size=image_size))
  robots = [first] + [SimRobot(first.config, world=first.world) for _ in range(count - 1)]
  return robots, ["simulated gm"] * count, None


def build_session(robots: int = 1, checkpoint=None, links: Sequence[str] = (), *, token: str | None = None,
                  pace_s: float = 0.5, predictor=None, warm_up: bool = True,
                  log: Callable[[str], None] = print, cameras: Sequence[str] = (), camera_file=None,
                  record=None, sequence_type: str | None = None, coverage: float | None = None, calibration=None,
                  confidence: float | None = None, assist=None):
  """The ``Session`` of a console: model, robots, assistant (started, and warmed up if asked).

  Args:
    robots: simulated robots (ignored with ``links``).
    checkpoint: a ``sats train`` workdir or a bundle, or None for the demo's model.
    links: ``HOST:PORT`` of cranes to drive instead of simulated ones.
    token: the link's shared token.
    pace_s: wall seconds between autonomous actions.
    predictor: a ready ``Predictor`` (tests), instead of loading one.
    warm_up: compile the model and the decoder before serving.
    log: where progress and the session's log lines go.
    cameras: one host camera source per link (``--camera``), or none.
    camera_file: the calibrated camera file (region of interest and palette), or None.
    record: a dataset folder every finished task is appended to, or None.
    sequence_type: the sequence type of the recorded tasks (None: ``recorded``).
    coverage: show the fewest suggestions that hold the next intended sequence with this probability
      (``Assistant``; needs a calibration), None: the top 5.
    calibration: the ``assist.calibration.Calibration`` to show probabilities with (default: the
      checkpoint's gm one, when it has one; else the raw probabilities are shown).
    confidence: theta of each row's accept length n* (what a number key runs), or None for the
      assistant's default (``assist.calibration.CONFIDENCE``).
    assist: the assistant's options (``assistant.AssistConfig``; default ``AssistConfig()``); ``coverage``
      and ``confidence``, where given, replace its fields (the console's flags).

  Returns:
    The started ``session.Session``.

  Raises:
    ValueError, FileNotFoundError: bad arguments or checkpoint.
    DatasetError: ``record`` holds something else.
    RobotError: a crane of ``links`` or a camera cannot be reached (tried before any model is loaded).
  """
  from sats_jax.assist import predictor as P  # pylint: disable=g-import-not-at-top
  from sats_jax.assist.assistant import AssistConfig, Assistant  # pylint: disable=g-import-not-at-top
  from sats_jax.console.session import Session  # pylint: disable=g-import-not-at-top
  palette, roi = camera_setup(cameras, links, camera_file)
  clients = connect_links(links, token, fetch_frames=not cameras) if links else []
  try:
    if predictor is None:
      if checkpoint is None:
        from sats_jax.assist import demo  # pylint: disable=g-import-not-at-top
        checkpoint = demo.default_model(demo.DemoConfig(), log=log)
      predictor = P.load_predictor(checkpoint)
      log(f"model: {checkpoint} ({predictor.image_size[0]}x{predictor.image_size[1]} frames, "
          f"c={predictor.context}, L={predictor.horizon})")
      if calibration is None:
        from sats_jax.assist import calibration as CAL  # pylint: disable=g-import-not-at-top
        calibration = CAL.load_calibration(checkpoint, "gm")
        log("model: probabilities " + ("calibrated (calibration.json, gm)" if calibration is not None else
                                        "raw: the model has no gm calibration (sats evaluate calibration --fit)"))
    overrides = {name: value for name, value in (("coverage", coverage), ("confidence", confidence))
                 if value is not None}
    config = AssistConfig.of(assist, **overrides)
    if config.coverage is not None and calibration is None:
      raise ValueError("--coverage needs a calibrated model: fit one with `sats evaluate calibration --fit`")
    height, width = predictor.image_size
    if height != width:
      raise ValueError(f"the console's robots have square cameras; the model takes {height}x{width}")
    robot_list, descriptions, segment_fn = make_robots(robots, height, clients, links, cameras=cameras,
                                                       palette=palette, roi=roi)
    recorder = None
    if record is not None:
      from sats_jax.data.recording import TaskRecorder  # pylint: disable=g-import-not-at-top
      recorder = TaskRecorder(record, height, sequence_type=sequence_type, recorded_by="console")
      log(f"recording: every finished task is appended to {record}")
  except BaseException:
    for client in clients:
      client.close()
    raise
  assistant = Assistant(robot_list, predictor, config, segment_fn=segment_fn, calibration=calibration)
  session = Session(assistant, links=descriptions, pace_s=pace_s, log=log, recorder=recorder)
  if warm_up:
    log(f"model: compiling the prediction and the decoder for {len(robot_list)} robot(s)...")
    log(f"model: ready in {session.warm_up():.1f} s")
  session.start()
  return session


def run_console(robots: int = 1, checkpoint=None, links: Sequence[str] = (), *, host: str = "127.0.0.1",
                port: int = 8000, token: str | None = None, pace_s: float = 0.5, stream=None,
                cameras: Sequence[str] = (), camera_file=None, record=None, sequence_type: str | None = None,
                coverage: float | None = None, confidence: float | None = None) -> int:
  """``sats console``: builds the session and serves it until Ctrl-C (see the module docstring).

  Returns:
    0 once stopped cleanly.

  Raises:
    ValueError, FileNotFoundError: bad arguments or checkpoint.
    RobotError: a robot link cannot be reached.
    OSError: the address cannot be bound.
  """
  from sats_jax.console.server import ConsoleServer  # pylint: disable=g-import-not-at-top
  stream = stream or sys.stdout

  def say(text: str) -> None:
    print(text, file=stream, flush=True)

  if not is_loopback(host):
    say(f"sats console: WARNING: binding {host}: anyone who can reach this port can drive the robots")
  session = build_session(robots, checkpoint, links, token=token, pace_s=pace_s, log=say, cameras=cameras,
                          camera_file=camera_file, record=record, sequence_type=sequence_type, coverage=coverage,
                          confidence=confidence)
  server = ConsoleServer(session, host, port, announce=say)
  try:
    server.serve_forever()
  finally:
    session.close()   # idempotent: also when binding failed
  return 0
