// The experimenter dashboard: a hash-routed single page over the admin API.
//   #/studies            studies, create from a template
//   #/study/ID           participants (enrol, link, Williams row, progress, withdraw/replace),
//                        configuration (edit until locked, then a new version), export
//   #/participant/ID     trials (invalidate with a reason, replay), answers, rankings, notes
//   #/live               every active session; watch one (camera + top-down frames, telemetry)
//   #/results/ID         Table I, Table II, the preference figure, per-participant drill-down
//   #/replay/UID         a trial's recorded samples on the top-down view
//   #/audit              the hash-chained audit log

import { ApiError, api, h, num, setCsrf, when } from "./api.js";
import { LiveMonitor, deviceText } from "./monitor.js";
import { boxPlot, participantKey, pathsFigure, powerPlot } from "./plots.js";
import { replayPlayer } from "./replay.js";

const main = document.getElementById("main");
const flash = document.getElementById("flash");
const nav = document.getElementById("nav");
let user = null;
let cleanup = [];
let loadingTimer = null;
let navSeq = 0; // incremented by every navigation; a view renders only if still current

// ---------------------------------------------------------------- helpers

function say(text, kind = "info") {
  flash.className = `flash ${kind}`;
  flash.textContent = text;
  flash.hidden = !text;
}

function errorText(err) {
  return err instanceof ApiError ? err.message : String(err);
}

/** Replace the page content; focus the heading so screen readers announce the new page. */
function page(title, ...content) {
  clearTimeout(loadingTimer);
  main.removeAttribute("aria-busy");
  const heading = h("h1", { tabindex: -1 }, title);
  main.replaceChildren(heading, ...content.filter((c) => c !== null && c !== undefined));
  document.title = `${title} · socnav-assist dashboard`;
  heading.focus({ preventScroll: true });
  return heading;
}

/** A data table in its scrolling card (`scroller`). */
function table(caption, columns, rows, attrs = {}) {
  const label = typeof caption === "string" ? caption : attrs.id || "table";
  return scroller(bareTable(caption, columns, rows, attrs), `${label} (scrolls sideways when it is wider than the screen)`);
}

function bareTable(caption, columns, rows, attrs = {}) {
  return h(
    "table",
    { class: "data", ...attrs },
    caption ? h("caption", {}, caption) : null,
    h("thead", {}, h("tr", {}, columns.map((c) => h("th", { scope: "col" }, c)))),
    h(
      "tbody",
      {},
      rows.length ? rows : h("tr", {}, h("td", { colspan: columns.length, class: "empty" }, "None yet.")),
    ),
  );
}

/** A wide table in a card that scrolls sideways inside itself when the screen is narrower
 * (the page never scrolls sideways); keyboard users can scroll it too (it is focusable). */
function scroller(tbl, label) {
  return h("div", { class: "table-card", tabindex: 0, role: "region", "aria-label": label }, tbl);
}

/** Ask to confirm an action in a modal dialog; resolves to true when confirmed. */
function askConfirm(title, text, confirmLabel, { danger = false } = {}) {
  return new Promise((resolve) => {
    const ok = h("button", { type: "submit", value: "ok", class: danger ? "danger" : "primary", id: "confirm-ok" }, confirmLabel);
    const dialog = h(
      "dialog",
      { class: "reason-dialog", "aria-labelledby": "confirm-title", "aria-describedby": "confirm-text" },
      h(
        "form",
        { method: "dialog" },
        h("h2", { id: "confirm-title" }, title),
        h("p", { id: "confirm-text", class: danger ? "warning" : "" }, text),
        h("div", { class: "actions" }, ok, h("button", { type: "button", onclick: () => dialog.close("cancel") }, "Cancel")),
      ),
    );
    dialog.addEventListener("close", () => {
      dialog.remove();
      resolve(dialog.returnValue === "ok");
    });
    document.body.append(dialog);
    dialog.showModal();
    ok.focus();
  });
}

/** Ask for a reason in a modal dialog; resolves to the text, or null when cancelled. */
function askReason(title, label = "Reason") {
  return new Promise((resolve) => {
    const input = h("textarea", { id: "reason-input", required: true, rows: 3, maxlength: 2000 });
    const dialog = h(
      "dialog",
      { class: "reason-dialog", "aria-labelledby": "reason-title" },
      h(
        "form",
        { method: "dialog" },
        h("h2", { id: "reason-title" }, title),
        h("label", { for: "reason-input" }, label),
        input,
        h(
          "div",
          { class: "actions" },
          h("button", { type: "submit", value: "ok", class: "primary", id: "reason-ok" }, "Confirm"),
          h("button", { type: "button", onclick: () => dialog.close("cancel") }, "Cancel"),
        ),
      ),
    );
    dialog.addEventListener("close", () => {
      const text = input.value.trim();
      dialog.remove();
      resolve(dialog.returnValue === "ok" && text ? text : null);
    });
    document.body.append(dialog);
    dialog.showModal();
    input.focus();
  });
}

async function copyText(text, button) {
  try {
    await navigator.clipboard.writeText(text);
    button.textContent = "Copied";
  } catch {
    button.textContent = "Select and copy";
  }
  setTimeout(() => (button.textContent = "Copy link"), 2000);
}

function linkField(p) {
  const id = `link-${p.id}`;
  const input = h("input", {
    id,
    type: "text",
    readonly: true,
    value: p.link,
    class: "link",
    "aria-label": `Participant link of ${p.code}`,
    onfocus: (e) => e.target.select(),
  });
  input.title = p.link;
  const button = h("button", { type: "button", class: "small" }, "Copy link");
  button.addEventListener("click", () => copyText(p.link, button));
  return h("span", { class: "linkfield" }, input, button);
}

/** A protocol step id ("learning:3", "questionnaire:2", "ranking:cooperation") in words. */
function humanStep(id) {
  const [kind, arg] = id.split(":");
  if (kind === "familiarization") return "familiarization drive";
  if (kind === "learning" || kind === "testing") return `${kind} trial ${Number(arg) + 1}`;
  if (kind === "questionnaire") return `questionnaire after block ${Number(arg) + 1}`;
  if (kind === "ranking") return `ranking: ${arg.replaceAll("_", " ")}`;
  return kind.replaceAll("_", " ");
}

function progressCell(p) {
  const pr = p.progress;
  const finished = pr.finished || pr.current_step === "done";
  return h(
    "span",
    { class: "progress", "data-done": pr.done, "data-steps": pr.steps },
    h("progress", { value: pr.done, max: pr.steps, "aria-label": `progress of ${p.code}` }),
    ` ${pr.done}/${pr.steps}`,
    finished
      ? h("span", { class: "step" }, " · finished")
      : pr.current_step
        ? h("span", { class: "step" }, ` · ${humanStep(pr.current_step)}`)
        : null,
    pr.on_break ? h("span", { class: "badge" }, "on a break") : null,
  );
}

/** A condition order "MC → H → …" that wraps only between conditions (never inside "V-T"). */
function orderText(conditions) {
  return conditions.map((c, i) => [i ? " → " : "", h("span", { class: "cond" }, c)]);
}

/** A live session's Device cell: what is on the device channel, and whether the loaded haptic
 * trial is held for want of a force device (or runs on the experimenter's override). */
function deviceCell(s) {
  const what = deviceText(s);
  if (s.force_blocked) {
    return h("span", {}, `${what} `, h("span", { class: "badge status-withdrawn", title: "The haptic trial cannot start: connect a force device or override on the monitor" }, "blocked: needs force"));
  }
  if (s.force_override && s.trial && s.force_override.uid === s.trial.uid) {
    return h("span", {}, `${what} `, h("span", { class: "badge status-locked", title: s.force_override.reason }, "without force (override)"));
  }
  return what;
}

function statusBadge(status) {
  return h("span", { class: `badge status-${status}` }, status);
}

/** Download the study's export zip (POST, recorded in the audit log). */
async function downloadExport(studyId, button) {
  button.disabled = true;
  say("Preparing the export…");
  try {
    const res = await api("POST", `/api/admin/studies/${studyId}/export`, undefined, { raw: true });
    const blob = await res.blob();
    const dispo = res.headers.get("Content-Disposition") || "";
    const match = /filename="?([^";]+)"?/.exec(dispo);
    const name = match ? match[1] : "socnav-export.zip";
    const url = URL.createObjectURL(blob);
    const a = h("a", { href: url, download: name, hidden: true });
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 60_000);
    const sha = res.headers.get("X-Export-Sha256") || "";
    say(`Export downloaded: ${name} (${Math.round(blob.size / 1024)} KB, sha256 ${sha.slice(0, 12)}…). It is recorded in the audit log.`, "ok");
  } catch (err) {
    say(`Export failed: ${errorText(err)}`, "error");
  } finally {
    button.disabled = false;
  }
}

function exportButton(studyId) {
  const b = h("button", { type: "button", id: "export-btn" }, "Download export (zip)");
  b.addEventListener("click", () => downloadExport(studyId, b));
  return b;
}

// ---------------------------------------------------------------- login

function loginView() {
  nav.hidden = true;
  const name = h("input", { id: "username", name: "username", autocomplete: "username", required: true });
  const pass = h("input", {
    id: "password",
    name: "password",
    type: "password",
    autocomplete: "current-password",
    required: true,
  });
  const err = h("p", { class: "error", role: "alert", id: "login-error" });
  const form = h(
    "form",
    { class: "login", id: "login-form" },
    h("label", { for: "username" }, "Username"),
    name,
    h("label", { for: "password" }, "Password"),
    pass,
    h("button", { type: "submit", class: "primary" }, "Log in"),
    err,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    err.textContent = "";
    try {
      const r = await api("POST", "/api/admin/login", { username: name.value, password: pass.value });
      setCsrf(r.csrf_token);
      setUser(r.username);
      location.hash = "#/studies";
      route();
    } catch (ex) {
      err.textContent = errorText(ex);
      pass.select();
    }
  });
  page("Experimenter login", form);
  name.focus();
}

function setUser(name) {
  user = name;
  nav.hidden = false;
  document.getElementById("who").textContent = name;
}

async function logout() {
  try {
    await api("POST", "/api/admin/logout");
  } catch {
    /* the session may already have ended */
  }
  user = null;
  setCsrf(null);
  location.hash = "#/login";
  route();
}

// ---------------------------------------------------------------- studies

async function studiesView() {
  const nav = navSeq;
  const studies = await api("GET", "/api/admin/studies");
  const rows = studies.map((s) =>
    h(
      "tr",
      {},
      h("td", {}, h("a", { href: `#/study/${s.id}` }, s.name)),
      h("td", {}, s.version),
      h("td", {}, s.locked ? statusBadge("locked") : statusBadge("editable")),
      h("td", {}, s.participants),
      h("td", {}, when(s.created_at)),
      h("td", {}, h("a", { href: `#/results/${s.id}` }, "Results")),
    ),
  );
  const template = h(
    "select",
    { id: "template" },
    studies.map((s) => h("option", { value: s.id }, `${s.name} (v${s.version})`)),
  );
  const name = h("input", { id: "new-name", required: true, maxlength: 128 });
  const config = h("textarea", { id: "new-config", rows: 14, spellcheck: "false", class: "mono" });
  const err = h("p", { class: "error", role: "alert" });
  async function loadTemplate() {
    if (!template.value) return;
    const s = await api("GET", `/api/admin/studies/${template.value}`);
    config.value = JSON.stringify(s.config, null, 2);
  }
  template.addEventListener("change", loadTemplate);
  const form = h(
    "form",
    { class: "stack", id: "create-study" },
    h("label", { for: "new-name" }, "Name of the new study"),
    name,
    h("label", { for: "template" }, "Template (its configuration is copied)"),
    template,
    h("label", { for: "new-config" }, "Configuration (JSON; edit before creating)"),
    config,
    h("button", { type: "submit", class: "primary" }, "Create study"),
    err,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    err.textContent = "";
    let cfg;
    try {
      cfg = JSON.parse(config.value);
    } catch (ex) {
      err.textContent = `The configuration is not valid JSON: ${ex.message}`;
      return;
    }
    try {
      const s = await api("POST", "/api/admin/studies", { name: name.value, config: cfg });
      say(`Created ${s.name} (version ${s.version}).`, "ok");
      location.hash = `#/study/${s.id}`;
    } catch (ex) {
      err.textContent = errorText(ex);
    }
  });
  if (nav !== navSeq) return; // a newer page was opened meanwhile
  page(
    "Studies",
    table("Every study version", ["Name", "Version", "Configuration", "Participants", "Created", ""], rows),
    h("section", { "aria-labelledby": "create-h" }, h("h2", { id: "create-h" }, "Create a study"), form),
  );
  await loadTemplate();
}

// ---------------------------------------------------------------- one study

async function studyView(id) {
  const nav = navSeq;
  const [study, people, balance] = await Promise.all([
    api("GET", `/api/admin/studies/${id}`),
    api("GET", `/api/admin/studies/${id}/participants`),
    api("GET", `/api/admin/studies/${id}/counterbalance`),
  ]);
  const codes = new Map(people.map((p) => [p.id, p.code]));
  const relation = (p) =>
    p.replaced_by_id
      ? h("div", { class: "reason" }, `by ${codes.get(p.replaced_by_id) ?? p.replaced_by_id}`)
      : p.replaces_id
        ? h("div", { class: "reason" }, `replaces ${codes.get(p.replaces_id) ?? p.replaces_id}`)
        : null;
  const rows = people.map((p) =>
    h(
      "tr",
      { "data-code": p.code },
      h("td", { class: "code" }, h("a", { href: `#/participant/${p.id}` }, p.code)),
      h("td", {}, statusBadge(p.status), relation(p)),
      h("td", { class: "num" }, p.williams_row),
      h("td", { class: "order" }, orderText(p.block_order)),
      h("td", {}, progressCell(p)),
      h("td", { class: "link-cell" }, linkField(p)),
      h("td", { class: "actions" }, participantActions(p, () => studyView(id))),
    ),
  );
  const closed = Boolean(study.closed_at);
  const enrol = h("button", { type: "button", class: "primary", id: "enrol-btn", disabled: closed }, "Enrol a participant");
  enrol.addEventListener("click", async () => {
    enrol.disabled = true;
    try {
      const p = await api("POST", `/api/admin/studies/${id}/participants`);
      say(`Enrolled ${p.code} (Williams row ${p.williams_row}). Send them the link.`, "ok");
      await studyView(id);
    } catch (ex) {
      say(errorText(ex), "error");
      enrol.disabled = false;
    }
  });
  const config = h("textarea", { id: "study-config", rows: 18, spellcheck: "false", class: "mono" });
  config.value = JSON.stringify(study.config, null, 2);
  const cfgErr = h("p", { class: "error", role: "alert" });
  const save = h("button", { type: "submit", class: "primary" }, study.locked ? "Save as a new version" : "Save");
  const cfgForm = h(
    "form",
    { class: "stack", id: "config-form" },
    h(
      "p",
      { class: "hint" },
      study.locked
        ? `Version ${study.version} is locked: a participant has started. Saving creates version ${study.version + 1}; existing participants keep their version.`
        : "Editable until the first participant gives consent; afterwards a save creates a new version.",
    ),
    h("label", { for: "study-config" }, "Configuration (JSON)"),
    config,
    save,
    cfgErr,
  );
  cfgForm.addEventListener("submit", async (e) => {
    e.preventDefault();
    cfgErr.textContent = "";
    let cfg;
    try {
      cfg = JSON.parse(config.value);
    } catch (ex) {
      cfgErr.textContent = `Not valid JSON: ${ex.message}`;
      return;
    }
    try {
      const s = await api("PUT", `/api/admin/studies/${id}`, { config: cfg });
      if (s.id !== study.id) {
        say(`Saved as version ${s.version} of ${s.name}.`, "ok");
        location.hash = `#/study/${s.id}`;
      } else {
        say("Configuration saved.", "ok");
        await studyView(id);
      }
    } catch (ex) {
      cfgErr.textContent = errorText(ex);
    }
  });
  const closeBtn = h("button", { type: "button", id: "close-btn", class: "danger" }, "Close the study");
  closeBtn.addEventListener("click", async () => {
    const ok = balance.balanced
      ? await askConfirm(`Close ${study.name} (version ${study.version})?`, `${balance.message} No one can be enrolled afterwards.`, "Close the study")
      : await askConfirm(
          `Close ${study.name} unbalanced?`,
          `${balance.message} Closing now leaves the condition orders unbalanced in the analysis. No one can be enrolled afterwards.`,
          "Close it unbalanced",
          { danger: true },
        );
    if (!ok) return;
    try {
      await api("POST", `/api/admin/studies/${id}/close`, { confirm_unbalanced: !balance.balanced });
      say(`${study.name} (version ${study.version}) is closed: no more enrolments.`, "ok");
      await studyView(id);
    } catch (ex) {
      say(errorText(ex), "error");
    }
  });
  if (nav !== navSeq) return; // a newer page was opened meanwhile
  page(
    `${study.name} (version ${study.version})`,
    h(
      "div",
      { class: "toolbar" },
      enrol,
      h("a", { href: `#/results/${id}`, class: "button" }, "Results"),
      h("a", { href: "#/live", class: "button" }, "Live monitor"),
      exportButton(id),
      closed ? statusBadge("closed") : closeBtn,
    ),
    closed ? h("p", { class: "hint", id: "closed-note" }, `Closed ${when(study.closed_at)}: no more enrolments.`) : null,
    counterbalanceSection(balance),
    table(
      `Participants (${people.length})`,
      ["Code", "Status", "Row", "Testing block order", "Progress", "Participant link", "Actions"],
      rows,
      { id: "participants" },
    ),
    powerSection(id),
    h(
      "details",
      { class: "config" },
      h("summary", {}, study.locked ? "Configuration (locked)" : "Configuration (editable)"),
      cfgForm,
    ),
  );
}

/** How many participants the effects seen so far need: the Friedman test's power per measure
 * and study size, from bootstrap studies of the study's complete participants (fetched after
 * the page is drawn). */
function powerSection(id) {
  const body = h("div", { id: "power", "aria-busy": "true" }, h("p", { class: "loading", role: "status" }, "Estimating power…"));
  (async () => {
    try {
      const p = await api("GET", `/api/admin/studies/${id}/results/power`);
      const few = Math.min(...p.measures.map((m) => m.participants)) < p.design_participants;
      body.replaceChildren(
        ...(p.measures.length
          ? [
              few
                ? h("p", { class: "flash warn", id: "power-warning", role: "note" }, `Fewer than ${p.design_participants} participants (one complete Williams design) so far: drawn from so few, chance differences look like effects, and the curves are optimistic.`)
                : null,
              powerPlot(p),
            ]
          : [h("p", { class: "empty" }, "No power curve yet: it needs two participants who completed every condition of a measure.")]),
      );
    } catch (ex) {
      body.replaceChildren(h("p", { class: "error", role: "alert" }, `The power curves could not be loaded: ${errorText(ex)}`));
    } finally {
      body.removeAttribute("aria-busy");
    }
  })();
  return h(
    "section",
    { "aria-labelledby": "power-h" },
    h("h2", { id: "power-h" }, "How many participants: power"),
    h(
      "p",
      { class: "hint" },
      "For each study size: the share of simulated studies, drawn with replacement from the participants who completed every condition so far, whose Friedman test across the conditions reaches p < 0.05. It says how many participants the differences seen so far need, not that they are real. Before anyone takes part, run simulated participants into the study: ./socnav pilot --study followed by its name.",
    ),
    body,
  );
}

/** The Williams rows in use: how many counted participants each row has, and the imbalance. */
function counterbalanceSection(b) {
  const most = Math.max(...b.rows.map((r) => r.counted));
  const rows = b.rows.map((r) =>
    h(
      "tr",
      { "data-row": r.row, class: r.counted < most ? "short" : null },
      h("td", { class: "num" }, r.row),
      h("td", { class: "order" }, orderText(r.block_order)),
      h("td", { class: "num" }, r.counted),
      h("td", { class: "num" }, r.completed),
      h("td", { class: "num" }, r.withdrawn),
    ),
  );
  return h(
    "section",
    { "aria-labelledby": "balance-h", id: "counterbalance" },
    h("h2", { id: "balance-h" }, "Counterbalancing (Williams rows)"),
    h(
      "p",
      { id: "balance-message", class: b.balanced ? "hint" : "flash warn", role: b.balanced ? null : "note" },
      b.message,
      ` Counted over every version of ${b.study}; withdrawn and replaced participants do not count (a replacement takes over the row).`,
    ),
    h(
      "details",
      { class: "rows" },
      h("summary", {}, `Rows used ${b.rows.map((r) => r.counted).join("/")}`),
      table(null, ["Row", "Testing block order", "Counted", "Completed", "Withdrawn / replaced"], rows, { id: "williams-rows", class: "data compact" }),
    ),
  );
}

function participantActions(p, refresh) {
  const out = [h("a", { href: `#/participant/${p.id}`, class: "button small" }, "Trials & notes")];
  if (p.status !== "withdrawn" && p.status !== "replaced") {
    const b = h("button", { type: "button", class: "small danger" }, "Withdraw");
    b.addEventListener("click", async () => {
      const reason = await askReason(`Withdraw ${p.code}`, "Reason for the withdrawal");
      if (!reason) return;
      try {
        await api("POST", `/api/admin/participants/${p.id}/withdraw`, { reason });
        say(`${p.code} withdrawn.`, "ok");
        await refresh();
      } catch (ex) {
        say(errorText(ex), "error");
      }
    });
    out.push(b);
  }
  if (p.status === "withdrawn") {
    const b = h("button", { type: "button", class: "small" }, "Enrol a replacement");
    b.addEventListener("click", async () => {
      try {
        const n = await api("POST", `/api/admin/participants/${p.id}/replace`);
        say(`${n.code} replaces ${p.code} (Williams row ${n.williams_row}).`, "ok");
        await refresh();
      } catch (ex) {
        say(errorText(ex), "error");
      }
    });
    out.push(b);
  }
  return out;
}

// ---------------------------------------------------------------- one participant

const METRIC_COLUMNS = [
  ["trial_time_s", "time (s)", 1],
  ["path_length_m", "path (m)", 1],
  ["intimate_intrusions", "intimate", 0],
  ["intimate_intrusions_robot_initiated", "intim. by robot", 0],
  ["personal_intrusions", "personal", 0],
  ["personal_intrusions_robot_initiated", "pers. by robot", 0],
  ["robot_initiated_intimate_per_min", "robot intim./min", 2],
  ["mean_disagreement", "disagr.", 2],
];

// A trial whose sim ran slower than this share of real time (an overloaded server) is marked:
// the participant saw the world in slow motion (metrics.realtime, see server/live/shard.py).
const SLOW_MOTION_BELOW = 0.95;

function realtimeCell(m) {
  const f = m.realtime ? m.realtime.realtime_factor : undefined;
  if (f === undefined) return h("td", { class: "num" }, "–");
  const slow = f < SLOW_MOTION_BELOW;
  return h(
    "td",
    {
      class: slow ? "num warn" : "num",
      title: slow
        ? `The simulation ran at ${num(f, 2)}× real time: the server was overloaded and the participant saw slow motion.`
        : "Simulated seconds per wall-clock second while the trial ran.",
    },
    `${num(f, 2)}×`,
    streamLine(m.stream),
  );
}

// What the camera stream delivered while the trial ran (metrics.stream, server/live/streamrate.py).
function streamLine(s) {
  if (!s || s.fps_mean == null) return null;
  const degraded = s.below_floor_s > 0 || s.jpeg_quality_min < 80;
  return h(
    "div",
    {
      class: degraded ? "stream warn" : "stream",
      title:
        `Frames the page acknowledged per running second: ${num(s.fps_mean, 1)} on average, ${num(s.fps_min_1s, 1)} in the worst second` +
        ` (${num(s.below_floor_s, 0)} s below the study's floor of ${num(s.floor_fps, 0)} fps); JPEG quality median ${s.jpeg_quality_median}, lowest ${s.jpeg_quality_min}.`,
    },
    `${num(s.fps_mean, 0)} fps · q${s.jpeg_quality_median}`,
  );
}

async function participantView(id) {
  const nav = navSeq;
  const d = await api("GET", `/api/admin/participants/${id}/drilldown`);
  const p = d.participant;
  const refresh = () => participantView(id);
  const phaseOrder = { familiarization: 0, learning: 1, testing: 2 };
  const trials = [...d.trials].sort(
    (a, b) =>
      phaseOrder[a.phase] - phaseOrder[b.phase] || a.index - b.index || a.attempt - b.attempt,
  );
  const trialRows = trials.map((t) => {
    const m = t.metrics || {};
    const canInvalidate = t.status === "completed" || t.status === "running";
    const inv = h("button", { type: "button", class: "small danger", "data-uid": t.uid }, "Invalidate");
    inv.addEventListener("click", async () => {
      const reason = await askReason(
        `Invalidate ${t.phase} trial ${t.index + 1} (attempt ${t.attempt})`,
        "Why does this trial not count?",
      );
      if (!reason) return;
      try {
        await api("POST", `/api/admin/trials/${t.uid}/invalidate`, { reason });
        say(`Trial invalidated; the participant will repeat it.`, "ok");
        await refresh();
      } catch (ex) {
        say(errorText(ex), "error");
      }
    });
    return h(
      "tr",
      { "data-uid": t.uid, "data-status": t.status },
      h("td", {}, t.phase),
      h("td", {}, `${t.index + 1}/${t.total}`),
      h("td", {}, t.block === null ? "–" : t.block + 1),
      h("td", {}, t.condition),
      h("td", {}, `${t.layout} · ${t.scenario}`),
      h("td", {}, t.attempt),
      h("td", {}, statusBadge(t.status), t.reason ? h("div", { class: "reason" }, t.reason) : null),
      h("td", { class: "num" }, t.samples),
      METRIC_COLUMNS.map(([key, , digits]) => h("td", { class: "num" }, key in m ? num(m[key], digits) : "–")),
      realtimeCell(m),
      h(
        "td",
        { class: "actions" },
        t.samples ? h("a", { href: `#/replay/${t.uid}`, class: "button small" }, "Replay") : null,
        canInvalidate ? inv : null,
      ),
    );
  });
  const answers = d.answers
    .filter((a) => a.value !== null)
    .map((a) =>
      h("tr", {}, h("td", {}, a.block === null ? "–" : a.block + 1), h("td", {}, a.condition), h("td", {}, a.item_id), h("td", { class: "num" }, a.value)),
    );
  const rankings = Object.entries(d.rankings).map(([criterion, order]) =>
    h("tr", {}, h("th", { scope: "row" }, criterion), h("td", {}, order.join(" > "))),
  );
  const noteText = h("textarea", { id: "note-text", rows: 4, maxlength: 20000, required: true });
  const noteForm = h(
    "form",
    { class: "stack", id: "note-form" },
    h("label", { for: "note-text" }, "New interview note"),
    noteText,
    h("button", { type: "submit", class: "primary" }, "Add note"),
  );
  noteForm.addEventListener("submit", async (e) => {
    e.preventDefault();
    if (!noteText.value.trim()) return;
    try {
      await api("POST", `/api/admin/participants/${id}/notes`, { text: noteText.value });
      say("Note saved.", "ok");
      await refresh();
    } catch (ex) {
      say(errorText(ex), "error");
    }
  });
  if (nav !== navSeq) return; // a newer page was opened meanwhile
  page(
    `Participant ${p.code}`,
    h(
      "dl",
      { class: "facts" },
      h("dt", {}, "Status"),
      h("dd", {}, statusBadge(p.status)),
      h("dt", {}, "Study"),
      h("dd", {}, h("a", { href: `#/study/${p.study_id}` }, `study ${p.study_id}`)),
      h("dt", {}, "Williams row"),
      h("dd", {}, p.williams_row),
      h("dt", {}, "Testing block order"),
      h("dd", {}, orderText(p.block_order)),
      h("dt", {}, "Progress"),
      h("dd", {}, progressCell(p)),
      h("dt", {}, "Participant link"),
      h("dd", {}, linkField(p)),
      p.replaces_id ? [h("dt", {}, "Replaces"), h("dd", {}, h("a", { href: `#/participant/${p.replaces_id}` }, `participant ${p.replaces_id}`))] : null,
      h("dt", {}, "Skill confidence"),
      h("dd", {}, d.skill_confidence ?? "–"),
    ),
    h("div", { class: "toolbar" }, participantActions(p, refresh).slice(1)),
    table(
      "Trials (every attempt)",
      ["Phase", "Trial", "Block", "Condition", "Layout · scenario", "Attempt", "Status", "Samples", ...METRIC_COLUMNS.map((c) => c[1]), "real time · stream", "Actions"],
      trialRows,
      { id: "trials" },
    ),
    h(
      "div",
      { class: "columns" },
      table("Post-block answers (1–7)", ["Block", "Condition", "Item", "Answer"], answers),
      table("Rankings (best first)", ["Criterion", "Order"], rankings),
    ),
    h(
      "section",
      { "aria-labelledby": "notes-h" },
      h("h2", { id: "notes-h" }, "Interview notes"),
      d.notes.length
        ? h("ol", { class: "notes" }, d.notes.map((n) => h("li", {}, h("time", {}, when(n.created_at)), h("p", {}, n.text))))
        : h("p", { class: "empty" }, "No notes yet."),
      noteForm,
    ),
  );
}

// ---------------------------------------------------------------- live monitor

const LAG_WARN_MS = 5; // the live session's tick-lag budget (issue: tick_lag_ms_p99 <= 5)

async function liveView() {
  const nav = navSeq;
  const watching = new Map();
  const list = h("div", { id: "live-sessions", "aria-live": "polite" });
  const monitors = h("div", { id: "monitors" });
  const load = h("p", { id: "server-load", class: "hint", "aria-live": "polite" });
  let stopped = false;

  function watch(s) {
    if (watching.has(s.participant_id)) return;
    // one trial clock everywhere: a watched session's row shows the monitor's telemetry clock
    const onClock = (text) => {
      const cell = list.querySelector(`tr[data-participant="${s.participant_id}"] td.clock`);
      if (cell) cell.textContent = text;
    };
    const mon = new LiveMonitor(s, { onClose: () => watching.delete(s.participant_id), onClock });
    watching.set(s.participant_id, mon);
    monitors.prepend(mon.el);
  }

  async function refreshLoad() {
    let st;
    try {
      st = await api("GET", "/api/live/stats");
    } catch {
      load.replaceChildren();
      return;
    }
    const lags = st.shards.map((s) => s.tick_lag_ms_p99).filter((v) => typeof v === "number");
    const lag = lags.length ? Math.max(...lags) : null;
    const text = `Server: ${st.sessions} live session${st.sessions === 1 ? "" : "s"} on ${st.shards.length} worker process${st.shards.length === 1 ? "" : "es"}; tick lag p99 ${lag === null ? "–" : `${num(lag, 1)} ms`} over the last second.`;
    const warnings = [];
    const restarts = st.shard_restarts || 0;
    if (restarts > 0) {
      warnings.push(
        `${restarts} worker process${restarts === 1 ? "" : "es"} died and ${restarts === 1 ? "was" : "were"} restarted since the server started: the trials running there were interrupted and offered again (the server's log says why).`,
      );
    }
    if (lag !== null && lag > LAG_WARN_MS && st.sessions > 0) {
      warnings.push(
        `Ticks start more than ${LAG_WARN_MS} ms late: this machine is overloaded. Participants see dropped frames and slow responses, and the simulation runs slower than real time. The README's "Capacity" section says how many participants a machine holds; run more machines against one PostgreSQL for more.`,
      );
    }
    load.className = warnings.length ? "flash error" : "hint";
    load.replaceChildren([text, ...warnings].join(" "));
  }

  async function refresh() {
    refreshLoad();
    let sessions;
    try {
      sessions = await api("GET", "/api/admin/live/sessions");
    } catch (ex) {
      list.replaceChildren(
        h("p", { class: "error" }, ex.status === 404 ? "This server has no live monitor endpoint." : errorText(ex)),
      );
      return;
    }
    const rows = sessions.map((s) => {
      const t = s.trial;
      const tel = s.telemetry || {};
      const on = watching.has(s.participant_id);
      const b = h(
        "button",
        { type: "button", class: "small primary", "data-watch": s.participant_id, "aria-pressed": String(on) },
        on ? "Watching" : "Watch",
      );
      b.addEventListener("click", () => {
        if (watching.has(s.participant_id)) {
          watching.get(s.participant_id).el.scrollIntoView({ block: "nearest" });
          return;
        }
        watch(s);
        b.textContent = "Watching";
        b.setAttribute("aria-pressed", "true");
      });
      return h(
        "tr",
        { "data-participant": s.participant_id },
        h("td", {}, s.participant_id ? h("a", { href: `#/participant/${s.participant_id}` }, s.participant_code) : "?"),
        h("td", {}, statusBadge(s.status)),
        h("td", {}, t ? `${t.phase} ${t.index + 1}/${t.total}` : "–"),
        h("td", {}, t ? t.condition : "–"),
        h(
          "td",
          { class: "num clock" },
          on && watching.get(s.participant_id).clockText
            ? watching.get(s.participant_id).clockText
            : s.trial_clock_s === null || s.trial_clock_s === undefined
              ? "–"
              : `${num(s.trial_clock_s, 1)} s`,
        ),
        h("td", {}, s.browser_connected ? "connected" : "not connected"),
        h("td", {}, deviceCell(s)),
        h("td", { class: "num" }, `${tel.intimate_intrusions ?? "–"} / ${tel.personal_intrusions ?? "–"}`),
        h("td", { class: "num" }, num(tel.disagreement, 2)),
        h("td", {}, b),
      );
    });
    // keep keyboard focus on the same control across the refresh
    const focused = document.activeElement;
    const focusKey =
      focused && list.contains(focused)
        ? focused.dataset.watch
          ? `[data-watch="${focused.dataset.watch}"]`
          : focused.getAttribute("href")
            ? `a[href="${focused.getAttribute("href")}"]`
            : null
        : null;
    list.replaceChildren(
      table(
        `Active sessions (${sessions.length}), refreshed ${new Date().toLocaleTimeString()}`,
        ["Participant", "Status", "Trial", "Condition", "Trial clock", "Browser", "Device", "Intrusions (int./pers.)", "Disagreement", ""],
        rows,
        { id: "sessions" },
      ),
    );
    if (focusKey) list.querySelector(focusKey)?.focus();
  }

  if (nav !== navSeq) return; // a newer page was opened meanwhile
  page("Live monitor", h("p", { class: "hint" }, "Every session with a connected participant. Watch one to see the participant's camera, the top-down view and the live measures."), load, list, monitors);
  await refresh();
  const timer = setInterval(() => !stopped && refresh(), 2000);
  cleanup.push(() => {
    stopped = true;
    clearInterval(timer);
    for (const mon of [...watching.values()]) mon.close();
  });
}

// ---------------------------------------------------------------- results

async function resultsView(id, exact = false, slow = false) {
  const nav = navSeq;
  const query = [exact ? "exact=true" : "", slow ? "include_slow=true" : ""].filter(Boolean).join("&");
  const q = query ? `?${query}` : "";
  // the page's own hash for a choice of options (route "#/results/ID?exact=1&slow=1")
  const optionsHash = (e, sl) => {
    const o = [e ? "exact=1" : "", sl ? "slow=1" : ""].filter(Boolean).join("&");
    return `#/results/${id}${o ? `?${o}` : ""}`;
  };
  const [study, res, people] = await Promise.all([
    api("GET", `/api/admin/studies/${id}`),
    api("GET", `/api/admin/studies/${id}/results${q}`),
    api("GET", `/api/admin/studies/${id}/participants`),
  ]);
  const drill = table(
    "Per-participant drill-down",
    ["Code", "Status", "Williams row", "Progress", ""],
    people.map((p) =>
      h(
        "tr",
        {},
        h("td", {}, p.code),
        h("td", {}, statusBadge(p.status)),
        h("td", {}, p.williams_row),
        h("td", {}, progressCell(p)),
        h("td", {}, h("a", { href: `#/participant/${p.id}`, class: "button small" }, "Trials, answers, rankings")),
      ),
    ),
    { id: "drilldown" },
  );
  const intro = h(
    "p",
    { class: "hint" },
    "Computed from every version of this study, without withdrawn or replaced participants; objective measures are the per-participant means over the completed testing trials. Statistics as R's friedman.test and pairwise.wilcox.test (paired, Bonferroni).",
  );
  if (!res.available) {
    if (nav !== navSeq) return; // a newer page was opened meanwhile
    page(`Results: ${study.name}`, h("p", { class: "empty", id: "no-results" }, `No results yet: ${res.message}.`), h("div", { class: "toolbar" }, exportButton(id)), drill);
    return;
  }
  const t1 = h("div", { class: "fragment", id: "table1" });
  t1.innerHTML = res.table1_html || "<p>No measures yet.</p>"; // server-escaped HTML
  const t2 = h("div", { class: "fragment", id: "table2" });
  t2.innerHTML = res.table2_html || "<p>No rankings yet.</p>";
  const figure = h("figure", { class: "chart" });
  if (res.criteria.length) {
    const select = h(
      "select",
      { id: "criterion" },
      res.criteria.map((c) => h("option", { value: c, selected: c === res.preference_criterion }, c.replaceAll("_", " "))),
    );
    const img = h("img", { id: "preference-figure", alt: "" });
    const links = h("span", { class: "links" });
    // the server recomputes the analysis and draws the figure: seconds on a busy machine
    const status = h("p", { id: "figure-status", class: "loading", role: "status" });
    let started = 0;
    let tickTimer = null;
    const settle = (text, cls) => {
      clearInterval(tickTimer);
      status.className = cls;
      status.textContent = text;
      status.hidden = !text;
    };
    img.addEventListener("load", () => {
      img.hidden = false;
      settle("", "loading");
    });
    img.addEventListener("error", () => {
      img.hidden = true;
      settle(`The figure could not be drawn (the server answered with an error). Try again, or download the tables below.`, "error");
    });
    const show = () => {
      const base = `/api/admin/studies/${id}/results/figure`;
      const q = `?criterion=${encodeURIComponent(select.value)}`;
      img.hidden = true;
      started = performance.now();
      clearInterval(tickTimer);
      status.hidden = false;
      status.className = "loading";
      const tick = () => {
        status.textContent = `Drawing the figure of ${select.value.replaceAll("_", " ")}… ${Math.round((performance.now() - started) / 1000)} s (the server recomputes the analysis; 10–20 s on a busy machine)`;
      };
      tick();
      tickTimer = setInterval(tick, 1000);
      cleanup.push(() => clearInterval(tickTimer));
      img.src = `${base}.svg${q}`;
      img.alt = `Stacked bars: how many participants gave each rank to each condition for ${select.value.replaceAll("_", " ")}`;
      links.replaceChildren(
        h("a", { href: `${base}.svg${q}`, download: `${select.value}.svg` }, "SVG"),
        " · ",
        h("a", { href: `${base}.png${q}`, download: `${select.value}.png` }, "PNG"),
      );
    };
    select.addEventListener("change", show);
    show();
    figure.append(
      h("figcaption", {}, h("label", { for: "criterion" }, "Rank distribution of "), select, " ", links),
      status,
      img,
    );
  }
  const exactBox = h("input", { type: "checkbox", id: "exact", checked: exact });
  exactBox.addEventListener("change", () => {
    location.hash = optionsHash(exactBox.checked, slow);
  });
  // slow-motion testing trials (server.analysis.from_db.slow_trial) are left out by default
  const slowInfo = res.summary && res.summary.slow_trials;
  const slowBox = h("input", { type: "checkbox", id: "include-slow", checked: slow });
  slowBox.addEventListener("change", () => {
    location.hash = optionsHash(exact, slowBox.checked);
  });
  const files = ["table1.csv", "table1.tex", "table2.csv", "table2.tex", "posthoc.csv", "summary.json"];
  const downloads = h(
    "p",
    { class: "downloads" },
    "Download: ",
    files.map((f, i) => [
      i ? " · " : "",
      h("a", { href: `/api/admin/studies/${id}/results/files/${f}${q}`, download: f }, f),
    ]),
  );
  const options = h(
    "p",
    { class: "options" },
    exactBox,
    " ",
    h("label", { for: "exact" }, "Exact post-hoc p (conditional distribution, also with ties) instead of R's default"),
    h("br"),
    slowBox,
    " ",
    h(
      "label",
      { for: "include-slow" },
      `Count the testing trials that ran in slow motion (${slowInfo ? slowInfo.count : 0}: real-time factor below the study's floor, else 0.9×; left out by default)`,
    ),
  );
  const power =
    res.underpowered && res.underpowered.length
      ? h(
          "div",
          { class: "flash warn", id: "friedman-warning", role: "note" },
          h("strong", {}, "Too few participants for the Friedman tests. "),
          `The p values below come from ${[...new Set(res.underpowered.map((u) => u.n))].sort((a, b) => a - b).map((n) => `n = ${n}`).join(", ")} complete participant${res.underpowered.every((u) => u.n === 1) ? "" : "s"}; read them only from n = ${res.friedman_min_n} on (one complete Williams design of the conditions: with fewer, the condition orders are not counterbalanced${res.underpowered.some((u) => u.n < 2) ? ", and with one participant there is nothing to test" : ""}). ${res.underpowered.length === Object.keys(res.summary.measures || {}).length ? "This holds for every measure of Table I." : `Affected: ${res.underpowered.map((u) => `${u.label} (n = ${u.n})`).join(", ")}.`}`,
        )
      : null;
  const boxes = h("div", { class: "plots", id: "boxplots", "aria-busy": "true" }, h("p", { class: "loading", role: "status" }, "Loading the box plots…"));
  const paths = h("div", { id: "paths", "aria-busy": "true" }, h("p", { class: "loading", role: "status" }, "Loading the recorded paths…"));
  loadPlots(id, boxes, paths, slow);
  const pm = res.summary.participant_measures || {};
  const pmRows = Object.entries(pm).map(([k, m]) =>
    h("tr", {}, h("th", { scope: "row" }, m.label || k), h("td", { class: "num" }, num(m.mean, 2)), h("td", { class: "num" }, num(m.sd, 2)), h("td", { class: "num" }, m.n)),
  );
  if (nav !== navSeq) return; // a newer page was opened meanwhile
  page(
    `Results: ${study.name}`,
    intro,
    options,
    h("div", { class: "toolbar" }, exportButton(id)),
    downloads,
    power,
    h("section", { "aria-labelledby": "t1-h" }, h("h2", { id: "t1-h" }, "Table I: objective and subjective measures"), t1),
    h(
      "section",
      { "aria-labelledby": "box-h" },
      h("h2", { id: "box-h" }, "Objective measures per condition"),
      h("p", { class: "hint" }, "Each dot is a participant's mean over their trials of the condition (what Table I tests); boxes span the quartiles with the median, whiskers reach the furthest value within 1.5 IQR, rings are values beyond."),
      boxes,
    ),
    h(
      "section",
      { "aria-labelledby": "paths-h" },
      h("h2", { id: "paths-h" }, "Trajectories per condition"),
      h("p", { class: "hint" }, "The robot's path in every analysed testing trial, per hall and condition; a colour per participant."),
      paths,
    ),
    h("section", { "aria-labelledby": "t2-h" }, h("h2", { id: "t2-h" }, "Table II: rankings (Borda count)"), t2),
    h("section", { "aria-labelledby": "fig-h" }, h("h2", { id: "fig-h" }, "Preference figure"), figure),
    pmRows.length ? table("Measured once per participant", ["Measure", "M", "SD", "n"], pmRows, { class: "data compact" }) : null,
    drill,
  );
}

/** Fill the results page's box plots and trajectory overlays (fetched after the tables). */
async function loadPlots(id, boxes, paths, slow = false) {
  const q = slow ? "?include_slow=true" : "";
  try {
    const b = await api("GET", `/api/admin/studies/${id}/results/boxplots${q}`);
    boxes.replaceChildren(...(b.measures.length ? b.measures.map(boxPlot) : [h("p", { class: "empty" }, "No objective measures yet.")]));
  } catch (ex) {
    boxes.replaceChildren(h("p", { class: "error", role: "alert" }, `The box plots could not be loaded: ${errorText(ex)}`));
  } finally {
    boxes.removeAttribute("aria-busy");
  }
  try {
    const p = await api("GET", `/api/admin/studies/${id}/results/paths${q}`);
    const out = [];
    for (const [name, byCondition] of Object.entries(p.layouts)) {
      const layout = await api("GET", `/api/admin/layouts/${encodeURIComponent(name)}`);
      const participants = [...new Set(Object.values(byCondition).flat().map((t) => t.participant))];
      out.push(
        h("h3", {}, name),
        participantKey(participants),
        h(
          "div",
          { class: "plots" },
          p.conditions.filter((c) => byCondition[c]).map((c) => pathsFigure(layout, c, byCondition[c], participants)),
        ),
      );
    }
    paths.replaceChildren(...(out.length ? out : [h("p", { class: "empty" }, "No recorded testing trials yet.")]));
  } catch (ex) {
    paths.replaceChildren(h("p", { class: "error", role: "alert" }, `The trajectories could not be loaded: ${errorText(ex)}`));
  } finally {
    paths.removeAttribute("aria-busy");
  }
}

// ---------------------------------------------------------------- replay

async function replayView(uid) {
  const nav = navSeq;
  const data = await api("GET", `/api/admin/trials/${encodeURIComponent(uid)}/replay`);
  const t = data.trial;
  const layout = await api("GET", `/api/admin/layouts/${encodeURIComponent(t.layout)}`);
  const m = t.metrics || {};
  if (nav !== navSeq) return; // a newer page was opened meanwhile
  page(
    `Replay: ${t.phase} trial ${t.index + 1}/${t.total}, ${t.condition}`,
    h(
      "p",
      {},
      h("a", { href: `#/participant/${t.participant_id}` }, "← back to the participant"),
      ` · ${t.layout}, ${t.scenario}, attempt ${t.attempt}, `,
      statusBadge(t.status),
      ` · ${t.samples} samples recorded at 60 Hz, drawn at ${num(60 / data.stride, 0)} Hz`,
      m.trial_time_s !== undefined ? ` · ${num(m.trial_time_s, 1)} s` : "",
    ),
    replayPlayer(layout, data),
  );
}

// ---------------------------------------------------------------- audit log

async function auditView() {
  const nav = navSeq;
  const body = h("tbody", {});
  const status = h("p", { id: "chain" });
  const more = h("button", { type: "button" }, "Load older entries");
  let oldest = null;
  async function load() {
    const q = oldest ? `?limit=100&before_seq=${oldest}` : "?limit=100";
    const r = await api("GET", `/api/admin/audit${q}`);
    status.className = r.chain_ok ? "ok" : "error";
    status.textContent = r.chain_ok
      ? "The hash chain is intact: no entry was changed or removed."
      : `The hash chain is broken at entry ${r.first_bad_seq}.`;
    for (const e of r.entries) {
      body.append(
        h(
          "tr",
          { "data-action": e.action },
          h("td", { class: "num" }, e.seq),
          h("td", {}, when(e.at)),
          h("td", {}, e.actor),
          h("td", {}, e.action),
          h("td", {}, e.target || "–"),
          h("td", { class: "mono" }, Object.keys(e.detail || {}).length ? JSON.stringify(e.detail) : ""),
        ),
      );
    }
    if (r.entries.length) oldest = r.entries[r.entries.length - 1].seq;
    more.hidden = r.entries.length < 100 || oldest <= 1;
  }
  more.addEventListener("click", load);
  if (nav !== navSeq) return; // a newer page was opened meanwhile
  page(
    "Audit log",
    status,
    scroller(
      h(
        "table",
        { class: "data", id: "audit" },
        h("caption", {}, "Newest first"),
        h("thead", {}, h("tr", {}, ["Seq", "Time", "Actor", "Action", "Target", "Detail"].map((c) => h("th", { scope: "col" }, c)))),
        body,
      ),
      "Audit log (scrolls sideways when it is wider than the screen)",
    ),
    more,
  );
  await load();
}

// ---------------------------------------------------------------- router

const ROUTES = [
  [/^#\/studies$/, () => studiesView()],
  [/^#\/study\/(\d+)$/, (m) => studyView(m[1])],
  [/^#\/participant\/(\d+)$/, (m) => participantView(m[1])],
  [/^#\/live$/, () => liveView()],
  [/^#\/results\/(\d+)(?:\?(exact=1)?&?(slow=1)?)?$/, (m) => resultsView(m[1], Boolean(m[2]), Boolean(m[3]))],
  [/^#\/replay\/([\w-]+)$/, (m) => replayView(m[1])],
  [/^#\/audit$/, () => auditView()],
];

async function route() {
  navSeq += 1;
  for (const f of cleanup) f();
  cleanup = [];
  const hash = location.hash || "#/studies";
  if (!user || hash === "#/login") {
    if (user && hash === "#/login") {
      location.hash = "#/studies";
      return;
    }
    loginView();
    return;
  }
  for (const a of nav.querySelectorAll("a[data-section]")) {
    const current = hash.startsWith(a.getAttribute("href"));
    if (current) a.setAttribute("aria-current", "page");
    else a.removeAttribute("aria-current");
  }
  const hit = ROUTES.find(([re]) => re.test(hash));
  if (!hit) {
    location.hash = "#/studies";
    return;
  }
  clearTimeout(loadingTimer);
  loadingTimer = setTimeout(() => {
    main.setAttribute("aria-busy", "true");
    main.replaceChildren(h("p", { class: "loading", role: "status" }, "Loading…"));
  }, 250);
  try {
    await hit[1](hash.match(hit[0]));
  } catch (err) {
    if (err instanceof ApiError && err.status === 401) {
      user = null;
      say("Your session ended; please log in again.", "error");
      loginView();
      return;
    }
    page("Something went wrong", h("p", { class: "error", role: "alert" }, errorText(err)));
  } finally {
    clearTimeout(loadingTimer);
    main.removeAttribute("aria-busy");
  }
}

async function boot() {
  document.getElementById("logout").addEventListener("click", logout);
  window.addEventListener("hashchange", () => {
    say("");
    route();
  });
  try {
    const me = await api("GET", "/api/admin/me");
    setCsrf(me.csrf_token);
    setUser(me.username);
  } catch {
    user = null;
  }
  await route();
}

boot();
