// The operator console's page: polls /api/state, draws it, sends verdicts. Every value from
// the stack goes into the page as text (textContent), never as markup; the graph picture is
// the console's own Graphviz SVG.
"use strict";

let shownPending = "";
let shownGraph = "";
let shownMissions = "";
let lastState = null;
// The mission shown: null follows the newest (a stack that runs one after another).
let chosen = null;

function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "class") node.className = v;
    else if (k.startsWith("data-")) node.setAttribute(k, v);
    else node[k] = v;
  }
  for (const child of children) {
    if (child === null || child === undefined) continue;
    node.append(typeof child === "string" || typeof child === "number" ? String(child) : child);
  }
  return node;
}

function badge(text, kind) {
  return el("span", { class: "badge " + (kind || text) }, text);
}

function fill(id, ...children) {
  const node = document.getElementById(id);
  node.replaceChildren(...children);
  node.classList.toggle("none", children.length === 0);
  return node;
}

function num(v, unit) {
  if (v === null || v === undefined) return "-";
  const text = Number.isInteger(v) ? String(v) : v.toFixed(unit === "s" && v >= 10 ? 1 : 3);
  return unit ? text + " " + unit : text;
}

async function decide(mission, decision, verdict, buttons, note) {
  buttons.forEach((b) => (b.disabled = true));
  const ack = document.getElementById("last-ack");
  ack.textContent = `sending ${verdict} on ${decision}...`;
  let answer;
  try {
    const response = await fetch("/api/decide", {
      method: "POST",
      headers: { "Content-Type": "application/json", "X-Console": "1" },
      body: JSON.stringify({ mission, decision_id: decision, verdict, note: note.value }),
    });
    answer = await response.json();
  } catch (error) {
    answer = { accepted: false, detail: String(error) };
  }
  ack.textContent = `${verdict} on ${decision}: ` +
    (answer.accepted ? "taken by the Task Planner" : "refused: " + answer.detail) +
    (answer.accepted && answer.detail ? ` (${answer.detail})` : "");
  ack.dataset.accepted = answer.accepted ? "yes" : "no";
  if (!answer.accepted) buttons.forEach((b) => (b.disabled = false));
}

function drawPending(m, now) {
  const pending = m ? m.pending : [];
  const ids = pending.map((p) => p.decision_id).join(",");
  if (ids !== shownPending) {
    shownPending = ids;
    const list = pending.map((p) => {
      const buttons = ["approve", "veto", "stop"].map((v) =>
        el("button", { class: v, "data-verdict": v, "data-decision": p.decision_id }, v));
      const note = el("input", { class: "note", type: "text", maxLength: 500,
        placeholder: "note (optional, recorded with the verdict)" });
      buttons.forEach((b) => b.addEventListener("click",
        () => decide(m.name, p.decision_id, b.dataset.verdict, buttons, note)));
      const onVeto = p.alternatives.length ? p.alternatives.join(", then ")
        : (p.kind === "alternative" ? "the failure node (the network expands)"
          : "the mission stops");
      return el("div", { class: "decision", "data-decision": p.decision_id },
        el("div", {}, badge(p.kind, "waiting"), ` graph ${p.graph_index}: `,
          el("span", { class: "proposal" }, p.proposal)),
        el("div", {}, "why asked: ", p.reason || "-"),
        el("div", {}, "a veto turns to: ", onVeto),
        el("div", {}, "no answer in ", el("span", { class: "countdown",
          "data-deadline": p.deadline_s === null ? "" : String(p.deadline_s) }, ""),
          ` → ${p.on_timeout}`),
        el("div", {}, ...buttons, note));
    });
    fill("pending-list", ...list);
    if (!list.length) fill("pending-list", "none").classList.add("none");
  }
  for (const node of document.querySelectorAll("#pending .countdown")) {
    const deadline = parseFloat(node.dataset.deadline);
    node.textContent = isNaN(deadline) ? "-" : num(Math.max(0, deadline - now), "s");
  }
}

function drawProgress(m) {
  const rows = [];
  const add = (k, v) => rows.push(el("div", {}, k), el("div", {}, v));
  if (!m) { fill("progress"); return; }
  const s = m.status || {};
  add("task", `${m.task || "-"} ${Object.entries(m.parameters).map(([k, v]) =>
    `${k}=${v}`).join(" ")}`);
  add("network depth", num(s.depth));
  add("active graph", num(s.graph_index));
  add("trying", m.trying ? el("span", {}, el("b", {}, m.trying.hyperarc), " ",
    el("span", { class: "mono" }, m.trying.actions.join("; "))) : (s.hyperarc
    ? `(last: ${s.hyperarc}, ${s.outcome})` : "-"));
  add("hyper-arcs executed", num(m.executed));
  add("actions executed", num(m.actions_executed));
  add("expansions", num(m.budgets.find((b) => b.name === "expansions").used));
  add("operator mode", m.operator ? `${m.operator.kinds.join(", ")}; ${m.operator.timeout_s} s, ` +
    `then ${m.operator.on_timeout}` : "off (the planner decides alone)");
  fill("progress", ...rows);
  const result = document.getElementById("result");
  result.className = m.result ? "ended" : "";
  result.textContent = m.result ? `ended: ${m.state}` + (m.result.message
    ? ` - ${m.result.message}` : "") : "";
}

function drawBudgets(m) {
  if (!m) { fill("budgets"); return; }
  const rows = [el("tr", {}, el("th", {}, "budget"), el("th", {}, "used"),
    el("th", {}, "limit"), el("th", {}, ""))];
  for (const b of m.budgets) {
    const unit = b.name.endsWith("_s") ? "s" : "";
    const share = b.limit ? Math.min(1, b.used / b.limit) : 0;
    const bar = el("div", { class: "bar" }, el("div", { class: share >= 1 ? "full" : "" }));
    bar.firstChild.style.width = `${Math.round(share * 100)}%`;
    rows.push(el("tr", {}, el("td", {}, b.name.replaceAll("_", " ")),
      el("td", {}, num(b.used, unit)), el("td", {}, b.limit === null ? "none" : num(b.limit, unit)),
      el("td", {}, b.limit === null ? "" : bar)));
  }
  fill("budgets", ...rows);
}

function arcChip(a) {
  const outcome = a.outcome;
  return el("span", { class: "arc " + outcome, title: a.actions.join("; ") },
    a.hyperarc, " ", badge(outcome),
    a.reason && a.reason !== "none" ? el("span", { class: "why" }, ` ${a.reason}`) : null);
}

function drawNetwork(m) {
  if (!m || !m.graphs.length) { fill("network"); return; }
  const rows = m.graphs.map((g) => el("div", {
    class: "graphrow" + (g.outcome === "active" ? " active" : ""),
    "data-graph": String(g.index) },
  el("span", { class: "gi" }, `G${g.index}`), badge(g.outcome),
  el("span", { class: "arcs" }, ...g.hyperarcs.map(arcChip), ...g.vetoed.map(arcChip))));
  fill("network", ...rows);
}

function drawLists(m, data) {
  const alts = m ? m.alternatives : [];
  fill("alternatives", ...alts.map((a) => el("div", {},
    `G${a.graph} `, el("b", {}, a.hyperarc), " ", badge(a.outcome), " ",
    a.reason, a.detail ? el("span", { class: "mono" }, ` (${a.detail})`) : null)));
  const taken = m ? m.taken : [];
  fill("taken", ...taken.map((t) => el("div", { "data-decision": t.decision_id },
    badge(t.verdict), ` ${t.kind}: ${t.proposal} - by ${t.by}`)));
  const world = data.world;
  fill("world", ...(world ? [el("div", {}, `revision ${world.revision}`),
    ...world.facts.map((f) => el("div", {}, f))] : []));
  fill("alive", ...data.alive.map((s) => el("div", {}, s)));
}

async function drawGraph(m) {
  const box = document.getElementById("graphpic");
  if (!m || !m.graph) return;
  const key = m.name + m.graph.sha256;
  if (key !== shownGraph) {
    shownGraph = key;
    document.getElementById("graphfile").textContent =
      `${m.graph.file} (sha256 ${m.graph.sha256.slice(0, 12)}...)`;
    const response = await fetch("/api/graph.svg?mission=" + encodeURIComponent(m.name));
    box.innerHTML = response.ok ? await response.text() : "";
    if (!response.ok) box.textContent = "no picture (Graphviz missing?)";
  }
  const mark = (name, cls) => {
    for (const g of box.querySelectorAll("g." + cls)) g.classList.remove(cls);
    const node = name && document.getElementById("arc:" + name.replace(/[^A-Za-z0-9_.:-]/g, "_"));
    if (node) node.classList.add(cls);
  };
  mark(m.trying ? m.trying.hyperarc : null, "current");
  mark(m.pending.length ? m.pending[0].proposal : null, "proposed");
}

function drawMissions(data) {
  const key = JSON.stringify(data.missions.map((x) => [x.name, x.state])) + chosen;
  if (key === shownMissions) return;
  shownMissions = key;
  const select = document.getElementById("missions");
  const options = [el("option", { value: "" }, "the newest mission")].concat(
    data.missions.map((x) => el("option", { value: x.name, selected: x.name === chosen },
      `${x.name} (${x.state})`)));
  select.replaceChildren(...options);
  select.style.display = data.missions.length > 1 ? "" : "none";
}

function draw(data) {
  const m = data.mission;
  drawMissions(data);
  document.getElementById("mission").textContent = m ? m.name : "no mission yet";
  const state = document.getElementById("state");
  state.textContent = m ? m.state : "idle";
  state.className = "badge " + (m ? m.state.split(" ")[0] : "");
  document.getElementById("approval").textContent = m && m.graph
    ? (m.graph.approved ? "approved: " : "UNAPPROVED: ") + m.graph.approval : "";
  drawPending(m, data.now_s);
  drawProgress(m);
  drawBudgets(m);
  drawNetwork(m);
  drawLists(m, data);
  drawGraph(m);
}

async function poll() {
  const banner = document.getElementById("banner");
  try {
    const query = chosen ? "?mission=" + encodeURIComponent(chosen) : "";
    const response = await fetch("/api/state" + query, { cache: "no-store" });
    lastState = await response.json();
    banner.style.display = "none";
    draw(lastState);
  } catch (error) {
    banner.textContent = "the console does not answer: " + error;
    banner.style.display = "block";
  }
  setTimeout(poll, 500);
}

document.getElementById("missions").addEventListener("change", (event) => {
  chosen = event.target.value || null;
  shownPending = "";
});
poll();
