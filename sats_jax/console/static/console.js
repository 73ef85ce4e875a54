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

// A plain accept (number key, click) runs the row's first n* steps (accept_steps: the most steps whose P(first m
// right) reaches the confidence), then stops for a fresh list; toDrop (Shift, the row's button) runs all of it.
function accept(position, toDrop) {
  const robot = selected();
  if (!robot || !robot.suggestions) return;
  const row = robot.suggestions.rows[position];
  if (!row) return;
  if (!toDrop && row.accept_steps < 1) {
    showError(`#${position + 1}: no step reaches P ${row.confidence}, so it has nothing to hand over; ` +
              `Shift+${position + 1} or its button runs it to its drop`);
    return;
  }
  const message = {type: "accept", robot: robot.id, row: row.row, list: robot.suggestions.list};
  if (!toDrop) message.steps = row.accept_steps;
  send(message);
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
      // One mark of attention: the mode badge says "needs attention"; the robot that has waited longest
      // also gets the pulsing red frame (class "attention").
      card.innerHTML = '<img alt=""><div><div class="name"></div><span class="mode"></span>' +
                       '<div class="info"></div></div>';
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

// One suggestion row, as the suggestion images draw it (sats_jax/decode/render.py): the rank, the headline (n* and
// P(first n* right), as text and as a bar), the plan, the whole p in small type, and the predicted frames with the
// step numbers over them, the action letters and the confidence strip (P(first m right) per step) under them.
function suggestionItem(row, position) {
  const li = document.createElement("li");
  li.className = "suggestion" + (row.accept_steps < 1 ? " no-accept" : "");
  li.dataset.row = row.row;
  li.dataset.steps = row.steps;
  li.dataset.accept = row.accept_steps;
  li.innerHTML = '<div class="rank"><span class="key"></span><span class="headline"></span>' +
                 '<div class="pbar"><div></div></div><span class="plan"></span>' +
                 '<span class="small"><span class="prob"></span> · <span class="runs"></span></span>' +
                 '<button class="to-drop"></button></div>' +
                 '<div class="strip"><div class="cells steps"></div><img alt=""><div class="cells letters"></div>' +
                 '<div class="cells conf"></div></div>';
  li.querySelector(".key").textContent = `#${position + 1}`;
  const headline = li.querySelector(".headline");
  const word = row.accept_steps === 1 ? "step" : "steps";
  headline.textContent = row.accept_prob === null
      ? `${row.accept_steps} steps · P < ${row.confidence}`
      : `${row.accept_steps} ${word} · P ${row.accept_prob.toFixed(2)}`;
  headline.title = row.accept_steps < 1
      ? `no step reaches P ${row.confidence}: only Shift+${position + 1} or its button runs this row`
      : `${row.handover}: ${position + 1} or a click runs these ${row.accept_steps}, then stops`;
  const fill = li.querySelector(".pbar div");
  fill.style.width = `${Math.max(2, 100 * Math.min(1, Math.max(0, row.accept_prob || 0)))}%`;
  fill.style.background = row.accept_colour;
  const prob = li.querySelector(".prob");
  prob.textContent = `${row.prob_label} ${row.prob.toFixed(2)} whole row`;
  prob.title = row.calibrated
      ? `chance that these actions, up to the drop, are what you intend next (calibrated; the model's raw number: ${row.prob_raw.toFixed(3)})`
      : "the model's raw probability of the whole row (this model has no calibration)";
  const plan = li.querySelector(".plan");
  plan.textContent = row.plan;
  plan.title = "what accepting to the drop runs, as runs of one action (×n: n times)";
  const hidden = row.steps - row.columns.length;
  const drops = row.letters.endsWith("D");   // else the row runs all L steps, no drop among them
  li.querySelector(".runs").textContent = `${row.steps} ${drops ? "to drop" : "in all"}` +
      (hidden > 0 ? ` (+${hidden} not shown)` : "");
  const toDrop = li.querySelector(".to-drop");
  toDrop.textContent = `${drops ? "to drop" : "run all"} (⇧${position + 1})`;
  toDrop.title = `run all ${row.steps} steps${drops ? ", to the drop" : ""} (Shift+${position + 1})`;
  const strip = li.querySelector(".strip");
  strip.style.setProperty("--columns", row.columns.length);
  strip.style.setProperty("--theta", row.confidence);
  for (const cell of row.columns) {
    const step = document.createElement("span");
    step.textContent = cell.step;
    strip.querySelector(".steps").appendChild(step);
    const letter = document.createElement("span");
    letter.textContent = cell.letter;
    if (!cell.runs) letter.className = "pale";
    else if (!cell.accept) letter.className = "faded";
    strip.querySelector(".letters").appendChild(letter);
    const conf = document.createElement("span");
    if (cell.p !== null) {
      conf.innerHTML = "<i></i><b></b>";
      conf.querySelector("i").style.height = `${100 * Math.min(1, Math.max(0, cell.p))}%`;
      conf.querySelector("i").style.background = cell.colour;
      conf.querySelector("b").textContent = cell.p.toFixed(2);
      conf.title = `P ${cell.p.toFixed(2)} that the first ${cell.step} are right`;
      conf.className = "p" + (cell.accept ? "" : " faded") + (cell.step === row.accept_steps ? " stop" : "");
    }
    strip.querySelector(".conf").appendChild(conf);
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
  status.textContent = running
      ? `executing the framed suggestion for ${robot.progress.total} steps; interrupt (Esc) to choose another`
      : (s.rows.length ? "" : "no suggestion above the threshold");
  s.rows.forEach((row, position) => {
    const li = suggestionItem(row, position);
    const toDrop = li.querySelector(".to-drop");
    if (running) {
      li.classList.add(row.row === s.row ? "executing" : "disabled");
      toDrop.disabled = true;
      if (row.row === s.row) li.title = `running ${robot.progress.total} steps: ${robot.progress.done}/${robot.progress.total}`;
    } else {
      li.title = row.accept_steps < 1
          ? `no step reaches P ${row.confidence}: Shift+${position + 1}, Shift+click or its button runs ${row.letters}`
          : `${row.handover}: click or ${position + 1} runs ${row.letters.slice(0, row.accept_steps)}, then stops; ` +
            `Shift+click, Shift+${position + 1} or its button runs ${row.letters}`;
      li.addEventListener("click", (event) => accept(position, event.shiftKey));
      toDrop.addEventListener("click", (event) => {
        event.stopPropagation();
        accept(position, true);
      });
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
  // Digits by their key position: Shift+1 types "!" (or another sign, by the layout), still key 1.
  const digit = /^(?:Digit|Numpad)([1-5])$/.exec(event.code) || (/^[1-5]$/.test(key) ? [key, key] : null);
  if (digit) accept(Number(digit[1]) - 1, event.shiftKey);
  else if (KEYS[key]) act(KEYS[key]);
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
