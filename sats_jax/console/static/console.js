// The SATS operator console page: draws the state the server sends over /ws and sends the operator's
// commands back (the message types are in sats_jax/console/protocol.py). The server owns the session:
// this page keeps nothing that a reload or a second browser would miss.
"use strict";

const KEYS = {ArrowUp: "F", ArrowDown: "B", ArrowLeft: "L", ArrowRight: "R", g: "G", d: "D", p: "P", n: "N"};
let ws = null;
let state = null;
let retry = 250;
let clockBase = {elapsed: 0, at: performance.now()};
let nextId = 1;

const $ = (id) => document.getElementById(id);

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  ws = new WebSocket(`${scheme}://${location.host}/ws`);
  ws.onopen = () => {
    retry = 250;
    $("connection").textContent = "connected";
    $("connection").classList.remove("offline");
  };
  ws.onmessage = (event) => {
    const msg = JSON.parse(event.data);
    if (msg.type === "state") draw(msg);
    else if (msg.type === "error") showError(msg.message);
  };
  ws.onclose = () => {
    $("connection").textContent = "disconnected: reconnecting…";
    $("connection").classList.add("offline");
    setTimeout(connect, retry);
    retry = Math.min(retry * 2, 4000);
  };
}

function send(message) {
  if (!ws || ws.readyState !== WebSocket.OPEN) {
    showError("not connected to the console");
    return;
  }
  ws.send(JSON.stringify({...message, id: nextId++}));
}

function showError(text) {
  const box = $("error");
  box.textContent = text;
  box.hidden = false;
  clearTimeout(showError.timer);
  showError.timer = setTimeout(() => { box.hidden = true; }, 4000);
}

function selected() {
  return state ? state.robots[state.selected] : null;
}

function act(letter) {
  const robot = selected();
  if (robot) send({type: "act", robot: robot.id, action: letter});
}

function accept(position) {
  const robot = selected();
  if (!robot || !robot.suggestions) return;
  const row = robot.suggestions.rows[position];
  if (row) send({type: "accept", robot: robot.id, row: row.row, list: robot.suggestions.list});
}

function interrupt() {
  const robot = selected();
  if (robot) send({type: "interrupt", robot: robot.id});
}

function select(id) {
  send({type: "select", robot: id});
}

function modeClass(mode) {
  return mode.replace(" ", "-");
}

function setImage(img, src) {
  if (src && img.getAttribute("src") !== src) img.setAttribute("src", src);
  if (!src) img.removeAttribute("src");
}

function drawRobots() {
  const box = $("robots");
  while (box.children.length > state.robots.length) box.lastChild.remove();
  state.robots.forEach((robot, i) => {
    let card = box.children[i];
    if (!card) {
      card = document.createElement("div");
      card.innerHTML = '<img alt=""><div><div class="name"></div><span class="mode"></span>' +
                       '<div class="flag">NEEDS ATTENTION</div><div class="info"></div></div>';
      card.addEventListener("click", () => select(i));
      box.appendChild(card);
    }
    card.className = "robot" + (i === state.selected ? " selected" : "") + (robot.attention ? " attention" : "");
    card.dataset.robot = i;
    card.dataset.mode = robot.mode;
    setImage(card.querySelector("img"), robot.frame);
    card.querySelector(".name").textContent = robot.name;
    const mode = card.querySelector(".mode");
    mode.textContent = robot.mode;
    mode.className = "mode " + modeClass(robot.mode);
    const progress = robot.progress ? ` · ${robot.progress.done}/${robot.progress.total}` : "";
    card.querySelector(".info").textContent =
        `${robot.link} · step ${robot.steps} · tasks ${robot.tasks_done}${progress}`;
  });
}

function drawDriver(robot) {
  $("driver-name").textContent = robot.name;
  const mode = $("mode");
  mode.textContent = robot.mode;
  mode.className = "mode " + modeClass(robot.mode);
  const camera = $("camera");
  setImage(camera, robot.frame);
  camera.dataset.step = robot.steps;
  camera.dataset.robot = robot.id;
  const progress = $("progress");
  progress.hidden = !robot.progress;
  if (robot.progress) {
    const p = robot.progress;
    $("progress-fill").style.width = `${(100 * p.done) / Math.max(1, p.total)}%`;
    $("progress-text").textContent = `autonomous ${p.done}/${p.total}` + (p.left ? `, next ${p.left}` : "");
  }
  document.querySelectorAll("button[data-action]").forEach((b) => {
    b.disabled = robot.dof === 3 && "PN".includes(b.dataset.action);
  });
  if (robot.error) showError(robot.error);
}

// One suggestion row, as the suggestion images draw it (sats_jax/decode/render.py): the rank, the probability as
// text and as a bar, and the predicted frames with the step numbers over them and the action letters under them.
function suggestionItem(row, position) {
  const li = document.createElement("li");
  li.className = "suggestion";
  li.dataset.row = row.row;
  li.dataset.steps = row.steps;
  li.innerHTML = '<div class="rank"><span class="key"></span><span class="prob"></span>' +
                 '<div class="pbar"><div></div></div><span class="plan"></span><span class="runs"></span></div>' +
                 '<div class="strip"><div class="cells steps"></div><img alt=""><div class="cells letters"></div></div>';
  li.querySelector(".key").textContent = `#${position + 1}`;
  const prob = li.querySelector(".prob");
  prob.textContent = `${row.prob_label} ${row.prob.toFixed(2)}`;
  prob.title = row.calibrated
      ? `chance that these actions, up to the drop, are what you intend next (calibrated; the model's raw number: ${row.prob_raw.toFixed(3)})`
      : "the model's raw probability (this model has no calibration)";
  const fill = li.querySelector(".pbar div");
  fill.style.width = `${Math.max(2, 100 * Math.min(1, Math.max(0, row.prob)))}%`;
  fill.style.background = row.colour;
  const plan = li.querySelector(".plan");
  plan.textContent = row.plan;
  plan.title = "what accepting runs, as runs of one action (×n: n times)";
  const hidden = row.steps - row.columns.length;
  li.querySelector(".runs").textContent = `runs ${row.steps}` + (hidden > 0 ? ` (+${hidden} not shown)` : "");
  const strip = li.querySelector(".strip");
  strip.style.setProperty("--columns", row.columns.length);
  for (const cell of row.columns) {
    const step = document.createElement("span");
    step.textContent = cell.step;
    strip.querySelector(".steps").appendChild(step);
    const letter = document.createElement("span");
    letter.textContent = cell.letter;
    if (!cell.runs) letter.className = "faded";
    strip.querySelector(".letters").appendChild(letter);
  }
  li.querySelector("img").src = row.strip;
  return li;
}

function drawSuggestions(robot) {
  const list = $("suggestion-list");
  const status = $("suggestion-status");
  const running = robot.progress && robot.executing;
  const s = running ? robot.executing : robot.suggestions;
  list.dataset.list = s ? s.list : -1;
  list.innerHTML = "";
  if (!s) {
    status.textContent = robot.computing ? "predicting…" :
        `manual control: suggestions after ${robot.needed} steps of the task (${robot.observed}/${robot.needed})`;
    return;
  }
  status.textContent = running ? "executing the framed suggestion; interrupt (Esc) to choose another" :
      (s.rows.length ? "" : "no suggestion above the threshold");
  s.rows.forEach((row, position) => {
    const li = suggestionItem(row, position);
    if (running) {
      li.classList.add(row.row === s.row ? "executing" : "disabled");
      if (row.row === s.row) li.title = `running ${row.letters}: ${robot.progress.done}/${robot.progress.total}`;
    } else {
      li.title = `accept: run ${row.letters} autonomously`;
      li.addEventListener("click", () => accept(position));
    }
    list.appendChild(li);
  });
}

function drawTally(t) {
  $("tally-manual").textContent = t.manual;
  $("tally-autonomous").textContent = t.autonomous;
  $("tally-car").textContent = t.car === null ? "-" : t.car.toFixed(2);
  $("tally-tasks").textContent = t.tasks_done;
  $("tally-accepted").textContent = t.accepted;
  $("tally-interrupts").textContent = t.interrupts;
  clockBase = {elapsed: t.elapsed_s, at: performance.now()};
  drawClock();
}

function drawClock() {
  if (!state || state.closed) return;
  const s = Math.floor(clockBase.elapsed + (performance.now() - clockBase.at) / 1000);
  $("tally-time").textContent = `${Math.floor(s / 60)}:${String(s % 60).padStart(2, "0")}`;
}

function draw(next) {
  state = next;
  document.body.dataset.version = state.version;
  drawRobots();
  const robot = selected();
  drawDriver(robot);
  drawSuggestions(robot);
  drawTally(state.tally);
  const log = $("log");
  log.textContent = state.log.join("\n");
  log.scrollTop = log.scrollHeight;
  if (state.closed) $("connection").textContent = "the console has stopped";
}

document.addEventListener("keydown", (event) => {
  if (event.ctrlKey || event.metaKey || event.altKey || !state) return;
  const key = event.key.length === 1 ? event.key.toLowerCase() : event.key;
  if (KEYS[key]) act(KEYS[key]);
  else if (key >= "1" && key <= "5") accept(Number(key) - 1);
  else if (key === "Escape" || key === " ") interrupt();
  else if (key === "Tab") select(state.attention !== null ? state.attention : (state.selected + 1) % state.robots.length);
  else return;
  event.preventDefault();
});

document.querySelectorAll("button[data-action]").forEach((b) => {
  b.addEventListener("click", () => act(b.dataset.action));
});
$("interrupt").addEventListener("click", interrupt);
$("new-task").addEventListener("click", () => {
  const robot = selected();
  if (robot) send({type: "new_task", robot: robot.id});
});
window.consoleState = () => state;   // the last state message (for scripts and tests)
setInterval(drawClock, 1000);
connect();
