// Watching one live session: WS /ws/admin/monitor/{participant_id} sends telemetry and trial
// messages (JSON) and binary frames (28-byte header "<4sIddi": magic, seq, sim time s, server
// send time s, last command seq; then a JPEG). Magic "SNF1" is the participant's camera view,
// "SNM1" the top-down map. Every drawn frame is acknowledged ({"type": "ack", view, seq}); the
// server keeps at most 2 frames in flight per view, so a slow dashboard never falls behind.

import { api, h, num } from "./api.js";

const HEADER_BYTES = 28;
const VIEWS = { SNF1: "camera", SNM1: "map" };

function readHeader(buf) {
  const dv = new DataView(buf);
  const magic = String.fromCharCode(dv.getUint8(0), dv.getUint8(1), dv.getUint8(2), dv.getUint8(3));
  return {
    magic,
    seq: dv.getUint32(4, true),
    simS: dv.getFloat64(8, true),
    sentS: dv.getFloat64(16, true),
    cmdSeq: dv.getInt32(24, true),
  };
}

/** What is on a session's device channel, from its connection state (the monitor's Device
 * field and the session list's Device column): "falcon (Novint Falcon), renders force". */
export function deviceText(m) {
  const kind = m.device ? `${m.device}${m.device_name ? ` (${m.device_name})` : ""}` : "none";
  return `${kind}, ${m.force_device ? "renders force" : "no force"}`;
}

/** One monitor panel: camera and map canvases, the telemetry readout, connection state. */
export class LiveMonitor {
  constructor(session, { onClose, onClock } = {}) {
    this.participantId = session.participant_id;
    this.code = session.participant_code || `#${session.participant_id}`;
    this.frames = { camera: 0, map: 0 };
    this.closed = false;
    this.onClose = onClose;
    // the trial clock: one source (the telemetry's trial_clock_s), shown in the telemetry and
    // the map's caption (the live map carries no time of its own), and passed to the list
    this.onClock = onClock;
    this.clockText = null;
    this.mapClock = h("span", { "data-field": "map-clock" }, "–");
    this.canvases = {
      camera: h("canvas", {
        width: 960,
        height: 540,
        class: "monitor-camera",
        role: "img",
        "aria-label": `${this.code}: the participant's camera view`,
      }),
      map: h("canvas", {
        width: 480,
        height: 300,
        class: "monitor-map",
        role: "img",
        "aria-label": `${this.code}: top-down map view`,
      }),
    };
    this.fields = {};
    const field = (key, label) => {
      this.fields[key] = h("dd", { "data-field": key }, "–");
      return [h("dt", {}, label), this.fields[key]];
    };
    this.state = h("span", { class: "conn wait", "data-field": "socket" }, "connecting");
    this.frameCount = h("span", { class: "frames", "data-field": "frames" }, "0 frames");
    this.el = h(
      "section",
      {
        class: "monitor",
        "aria-label": `Live monitor of ${this.code}`,
        "data-participant": this.participantId,
      },
      h(
        "header",
        {},
        h("h3", {}, `Watching ${this.code}`),
        this.state,
        this.frameCount,
        h("button", { type: "button", onclick: () => this.close() }, "Stop watching"),
      ),
      this.buildAlert(),
      h(
        "div",
        { class: "monitor-views" },
        h("figure", {}, this.canvases.camera, h("figcaption", {}, "Participant's camera")),
        h("figure", {}, this.canvases.map, h("figcaption", {}, "Top-down view · trial clock ", this.mapClock)),
      ),
      h(
        "dl",
        { class: "telemetry" },
        field("trial", "Trial"),
        field("condition", "Condition"),
        field("status", "Status"),
        field("clock", "Trial clock"),
        field("speed", "Speed"),
        field("intrusions", "Intrusions (intimate / personal)"),
        field("clearance", "Nearest clearance"),
        field("disagreement", "Disagreement"),
        field("assist", "Assistant"),
        field("connection", "Browser / device"),
        field("device", "Device"),
        field("realtime", "Real time"),
        field("stream", "Stream sent (fps / JPEG quality)"),
        field("client", "Participant's page (fps / input latency)"),
      ),
    );
    if (session.trial) this.showTrial({ ...session.trial, status: session.status });
    this.connect();
  }

  connect() {
    const proto = location.protocol === "https:" ? "wss" : "ws";
    const ws = new WebSocket(`${proto}://${location.host}/ws/admin/monitor/${this.participantId}`);
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = () => this.setState("ok", "connected");
    ws.onmessage = (ev) => {
      if (typeof ev.data === "string") this.onMessage(JSON.parse(ev.data));
      else this.onFrame(ev.data);
    };
    ws.onclose = (ev) => {
      if (this.closed) return;
      if (ev.code === 4401) this.setState("bad", "login required: reload and log in");
      else if (ev.code === 4404) this.setState("bad", "unknown participant");
      else {
        this.setState("bad", "disconnected, retrying…");
        setTimeout(() => !this.closed && this.connect(), 2000);
      }
    };
  }

  setState(cls, text) {
    this.state.className = `conn ${cls}`;
    this.state.textContent = text;
  }

  onMessage(msg) {
    if (msg.type === "telemetry") this.showTelemetry(msg);
    else if (msg.type === "trial") this.showTrial(msg);
    else if (msg.type === "refused" && msg.action === "start") {
      this.alertText.textContent = `Start refused: ${msg.message}`;
    }
  }

  /** What the experimenter must act on: a haptic trial without a force device (with the
   * override: a reason, recorded in the audit log and the trial's events), a trial paused
   * because the machine cannot keep real time. */
  buildAlert() {
    this.alertText = h("p", { "data-field": "alert-text" });
    this.reason = h("input", {
      type: "text",
      maxlength: 2000,
      placeholder: "Reason (recorded)",
      "aria-label": "Reason for starting without a force device",
    });
    this.overrideMsg = h("span", { "data-field": "override-msg" });
    this.override = h(
      "p",
      {},
      this.reason,
      " ",
      h("button", { type: "button", onclick: () => this.overrideForce() }, "Let it start without force"),
      " ",
      this.overrideMsg,
    );
    this.alert = h("div", { class: "flash warn", "data-field": "alert", hidden: true },
      this.alertText, this.override);
    return this.alert;
  }

  showAlert(t) {
    const blocked = t.start_blocked;
    const slow = t.status === "paused" && t.pause_reason === "slow_motion";
    this.alert.hidden = !blocked && !slow;
    this.override.hidden = !blocked;
    if (blocked) {
      this.alertText.textContent =
        "This haptic trial cannot start: no force device is connected (the participant is told " +
        "to connect the joystick and run the bridge).";
    } else if (slow) {
      this.alertText.textContent =
        "Paused: the machine cannot run this trial in real time (below the study's real-time " +
        "floor). It resumes by itself when the machine keeps up.";
    }
  }

  async overrideForce() {
    const reason = this.reason.value.trim();
    if (!reason) {
      this.overrideMsg.textContent = "Give a reason first.";
      return;
    }
    try {
      await api("POST", `/api/admin/live/${this.participantId}/force-override`, { reason });
      this.overrideMsg.textContent = "Recorded: the trial may start without force.";
      this.reason.value = "";
    } catch (e) {
      this.overrideMsg.textContent = e.message;
    }
  }

  showTrial(t) {
    this.trial = { ...(this.trial || {}), ...Object.fromEntries(Object.entries(t).filter(([, v]) => v !== null && v !== undefined)) };
    const k = this.trial;
    if (k.phase) {
      const parts = [`${k.phase} ${Number(k.index) + 1}/${k.total}`];
      if (k.block !== undefined) parts.push(`block ${k.block + 1}`);
      if (k.layout) parts.push(`${k.layout}, ${k.scenario}`);
      this.fields.trial.textContent = parts.join(" · ");
    }
    if (k.condition) this.fields.condition.textContent = k.condition;
    if (t.status) this.fields.status.textContent = t.status;
    if ("start_blocked" in t || "pause_reason" in t) this.showAlert(t);
  }

  showTelemetry(m) {
    const f = this.fields;
    if (m.status) f.status.textContent = m.status;
    if ("trial_clock_s" in m) this.showClock(m.trial_clock_s);
    if ("v_mps" in m) f.speed.textContent = `${num(m.v_mps, 2)} m/s`;
    if ("intimate_intrusions" in m || "personal_intrusions" in m) {
      f.intrusions.textContent = `${m.intimate_intrusions ?? "–"} / ${m.personal_intrusions ?? "–"}`;
    }
    if ("nearest_clearance_m" in m) {
      const c = m.nearest_clearance_m;
      f.clearance.textContent =
        c === null || c === undefined || c >= 99 ? "no one near" : `${num(c, 2)} m`;
    }
    if ("disagreement" in m) f.disagreement.textContent = num(m.disagreement, 2);
    if ("tier" in m || "guidance_visible" in m) {
      f.assist.textContent =
        `${m.tier ?? "–"}; guidance ${m.guidance_visible ? "shown" : "hidden"}`;
    }
    if ("browser_connected" in m || "device_connected" in m) {
      const yes = (v) => (v ? "connected" : "not connected");
      f.connection.textContent = `${yes(m.browser_connected)} / ${yes(m.device_connected)}`;
    }
    if ("force_device" in m) {
      const over = m.force_override ? `; override: ${m.force_override.reason}` : "";
      f.device.textContent = `${deviceText(m)}${over}`;
    }
    if ("realtime_factor" in m) {
      const rf = m.realtime_factor;
      f.realtime.textContent = rf == null ? "–" : `${num(rf, 2)}×${m.slow_motion ? " — slow motion!" : ""}`;
      f.realtime.classList.toggle("warn", !!m.slow_motion);
    }
    if (m.stream) {
      const s = m.stream;
      const reduced = s.fps < 30 || s.jpeg_quality < 80;
      f.stream.textContent = `${num(s.fps, 0)} fps / quality ${s.jpeg_quality}${reduced ? " — reduced (server or connection busy)" : ""}`;
      f.stream.classList.toggle("warn", reduced);
    }
    if ("client" in m) {
      const c = m.client;
      f.client.textContent = c ? `${num(c.fps, 1)} fps / ${num(c.latency_ms, 0)} ms` : "–";
    }
  }

  showClock(clockS) {
    const text = `${num(clockS, 1)} s`;
    this.clockText = text;
    this.fields.clock.textContent = text;
    this.mapClock.textContent = text;
    if (this.onClock) this.onClock(text);
  }

  async onFrame(buf) {
    if (buf.byteLength <= HEADER_BYTES) return;
    const head = readHeader(buf);
    const view = VIEWS[head.magic];
    if (!view) return;
    try {
      const bitmap = await createImageBitmap(
        new Blob([new Uint8Array(buf, HEADER_BYTES)], { type: "image/jpeg" }),
      );
      const canvas = this.canvases[view];
      if (canvas.width !== bitmap.width || canvas.height !== bitmap.height) {
        canvas.width = bitmap.width;
        canvas.height = bitmap.height;
      }
      canvas.getContext("2d").drawImage(bitmap, 0, 0);
      bitmap.close();
      this.frames[view] += 1;
      this.frameCount.textContent =
        `${this.frames.camera} camera / ${this.frames.map} map frames`;
      this.frameCount.dataset.camera = this.frames.camera;
      this.frameCount.dataset.map = this.frames.map;
    } finally {
      if (this.ws.readyState === WebSocket.OPEN) {
        this.ws.send(JSON.stringify({ type: "ack", view, seq: head.seq }));
      }
    }
  }

  close() {
    this.closed = true;
    if (this.ws) this.ws.close();
    this.el.remove();
    if (this.onClose) this.onClose(this);
  }
}
