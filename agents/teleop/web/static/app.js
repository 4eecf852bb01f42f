// The browser teleop page: relays the phone's sensors or a WebHID Wii Remote's raw reports to the
// server (which decodes and plays them: agents/teleop/web), draws the frames it streams back, and
// measures, per orientation change, the time until the first frame computed from it is drawn.
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const G = 9.80665;
  const WII_FILTERS = [{ vendorId: 0x057e, productId: 0x0306 }, { vendorId: 0x057e, productId: 0x0330 }];

  // What the page did and measured, for people (the HUD) and for the browser tests.
  const teleop = (window.teleop = {
    stats: { latencies: [], frames: 0, firstFrameAt: null, lastFrameAt: null, orientations: 0, hidReports: 0 },
    ready: null, state: null, saved: null, errors: [], hidOut: [], device: null,
  });
  let ws = null;
  let hid = null;
  let hidChain = Promise.resolve();
  let seq = 0;
  let last = { beta: null, gamma: null, t: 0 }; // the latest orientation reading
  let pending = []; // [seq, time] of orientation changes not yet seen in a drawn frame
  let frameState = null; // the state message announcing the next binary frame
  let drawing = Promise.resolve(); // frames are drawn one after another, in the order they came
  let countdownTimer = null;
  const canvas = $("pan");
  const ctx = canvas.getContext("2d");

  function show(text, isError = false) {
    const el = $("message");
    el.textContent = text;
    el.classList.toggle("error", isError);
    if (isError) teleop.errors.push(text);
  }

  function send(message) {
    if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(message));
  }

  function playerName() {
    const name = $("player").value.trim();
    if (!name) {
      show("Type your name first: it names your dataset.", true);
      $("player").focus();
    }
    return name;
  }

  function connect(device, extras) {
    teleop.device = device;
    return new Promise((resolve, reject) => {
      ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
      ws.binaryType = "blob";
      ws.onopen = () => {
        send({ type: "hello", player: $("player").value.trim(), device,
               user_agent: navigator.userAgent.slice(0, 400), ...extras });
        // a reading from before the socket opened: a phone held still sends no other
        if (last.beta !== null) send({ type: "orientation", beta: last.beta, gamma: last.gamma, t: last.t, seq });
        resolve();
      };
      ws.onerror = () => reject(new Error("cannot reach the server"));
      ws.onmessage = (event) => {
        if (typeof event.data === "string") return onText(JSON.parse(event.data));
        const state = frameState;
        drawing = drawing.then(() => drawFrame(event.data, state)).catch((err) => show(`frame: ${err}`, true));
      };
      ws.onclose = () => {
        if (!teleop.saved) show("The connection closed. Reload the page to play again.", true);
      };
    });
  }

  function startGame(device) {
    $("join").hidden = true;
    $("game").hidden = false;
    for (const el of document.querySelectorAll(".phone-only")) el.hidden = device !== "phone";
    for (const el of document.querySelectorAll(".webhid-only")) el.hidden = device !== "webhid";
    if (navigator.wakeLock) navigator.wakeLock.request("screen").catch(() => {});
  }

  // --- messages from the server ----------------------------------------------------------------
  function onText(message) {
    switch (message.type) {
      case "ready":
        teleop.ready = message;
        show(message.dataset ? `Recording to ${message.dataset}` : "Playing (not recorded)");
        break;
      case "episode":
        countdown(message);
        break;
      case "state":
        teleop.state = message;
        if (message.step === 1) hideBanner();
        if (message.frame) frameState = message;
        hud(message);
        break;
      case "hid_out":
        hidOut(message.report);
        break;
      case "vibrate":
        if (navigator.vibrate) navigator.vibrate(message.ms);
        break;
      case "saved":
        teleop.saved = message;
        hideBanner();
        show(message.dataset
          ? `Saved ${message.episodes} episode(s) to ${message.dataset}. Thank you! Reload to play again.`
          : `Nothing saved (${message.detail || "not recording"}). Reload to play again.`);
        $("controls").hidden = true;
        break;
      case "error":
        show(message.message, true);
        break;
    }
  }

  function countdown(message) {
    const banner = $("banner");
    let left = Math.ceil(message.countdown);
    $("hud-episode").textContent = `episode ${message.episode + 1}/${message.episodes}: get ready`;
    clearInterval(countdownTimer);
    if (left <= 0) return hideBanner();
    banner.hidden = false;
    banner.textContent = String(left);
    countdownTimer = setInterval(() => {
      left -= 1;
      if (left <= 0) hideBanner();
      else banner.textContent = String(left);
    }, 1000);
  }

  function hideBanner() {
    clearInterval(countdownTimer);
    $("banner").hidden = true;
  }

  async function drawFrame(blob, state) {
    const bitmap = await createImageBitmap(blob);
    if (canvas.width !== bitmap.width || canvas.height !== bitmap.height) {
      canvas.width = bitmap.width;
      canvas.height = bitmap.height;
    }
    ctx.drawImage(bitmap, 0, 0);
    bitmap.close();
    const now = performance.now();
    const stats = teleop.stats;
    stats.frames += 1;
    if (stats.firstFrameAt === null) stats.firstFrameAt = now;
    stats.lastFrameAt = now;
    if (state) {
      while (pending.length && pending[0][0] <= state.input_seq) stats.latencies.push(now - pending.shift()[1]);
    }
    send({ type: "ack" });
  }

  function median(values) {
    if (!values.length) return null;
    const sorted = [...values].sort((a, b) => a - b);
    return sorted[Math.floor(sorted.length / 2)];
  }

  function hud(s) {
    const stats = teleop.stats;
    const seconds = (stats.lastFrameAt - stats.firstFrameAt) / 1000;
    const fps = seconds > 0 ? (stats.frames - 1) / seconds : 0;
    const lat = median(stats.latencies.slice(-60));
    const r = teleop.ready || {};
    $("hud-episode").textContent =
      `${r.player || ""} · episode ${s.episode + 1}/${r.episodes || "?"} · step ${s.step}/${s.max_steps || "?"}`;
    $("hud-pose").textContent = `pan pitch ${s.pose_deg[0].toFixed(1)}° roll ${s.pose_deg[1].toFixed(1)}°` +
      ` → ${s.target_deg[0].toFixed(1)}° ${s.target_deg[1].toFixed(1)}°${s.clutched ? " · CLUTCH" : ""}`;
    $("hud-score").textContent = `spilled ${(100 * s.spilled).toFixed(1)} % · flicks ${s.flicks} · gain ` +
      `${s.gain.toFixed(2)}${s.success ? " · SUCCESS" : ""}`;
    $("hud-link").textContent = `${fps.toFixed(0)} fps` + (lat === null ? "" : ` · latency ${lat.toFixed(0)} ms`);
  }

  // --- phone ---------------------------------------------------------------------------------
  function onOrientation(event) {
    if (event.beta === null || event.gamma === null) return;
    seq += 1;
    teleop.stats.orientations += 1;
    send({ type: "orientation", beta: event.beta, gamma: event.gamma, t: event.timeStamp, seq });
    // a change counts from the first frame on (before it, the server is still making the env)
    const changed = event.beta !== last.beta || event.gamma !== last.gamma;
    if (changed && teleop.stats.firstFrameAt !== null) {
      pending.push([seq, event.timeStamp]);
      if (pending.length > 1000) pending = pending.slice(-1000);
    }
    last = { beta: event.beta, gamma: event.gamma, t: event.timeStamp };
  }

  function onMotion(event) {
    const a = event.accelerationIncludingGravity;
    if (!a || a.x === null || a.y === null || a.z === null) return;
    send({ type: "motion", g: Math.hypot(a.x, a.y, a.z) / G, t: event.timeStamp });
  }

  async function askSensorPermission() {
    // iOS Safari asks from a tap (both requests made in the tap itself, before any await);
    // elsewhere the events just flow in a secure context.
    const asks = [window.DeviceOrientationEvent, window.DeviceMotionEvent]
      .filter((Sensor) => Sensor && typeof Sensor.requestPermission === "function")
      .map((Sensor) => Sensor.requestPermission());
    const answers = await Promise.all(asks);
    if (answers.some((answer) => answer !== "granted")) {
      throw new Error("motion sensors were not allowed (Settings > Safari > Motion & Orientation Access)");
    }
  }

  async function playPhone() {
    if (!playerName()) return;
    if (!window.isSecureContext) {
      show("The sensors need a secure page: open the https:// address the server printed.", true);
      return;
    }
    try {
      await askSensorPermission();
    } catch (err) {
      show(String(err.message || err), true);
      return;
    }
    window.addEventListener("deviceorientation", onOrientation);
    window.addEventListener("devicemotion", onMotion);
    startGame("phone");
    try {
      await connect("phone", {});
    } catch (err) {
      show(String(err.message || err), true);
      return;
    }
    setTimeout(() => {
      if (teleop.stats.orientations === 0 && !teleop.saved) {
        show("No tilt readings yet: this device may have no orientation sensor, or the browser blocks it.", true);
      }
    }, 3000);
  }

  function holdButton(id, name) {
    const el = $(id);
    const up = () => {
      if (!el.classList.contains("held")) return;
      el.classList.remove("held");
      send({ type: "button", name, down: false, t: performance.now() });
    };
    el.addEventListener("pointerdown", (event) => {
      event.preventDefault();
      el.classList.add("held");
      send({ type: "button", name, down: true, t: performance.now() });
    });
    for (const type of ["pointerup", "pointercancel", "pointerleave"]) el.addEventListener(type, up);
  }

  function tapButton(id, name) {
    $(id).addEventListener("click", () => {
      const t = performance.now();
      send({ type: "button", name, down: true, t });
      send({ type: "button", name, down: false, t });
    });
  }

  // --- Wii Remote over WebHID: the page only relays bytes; the server speaks the protocol ---------
  function hexToBytes(hex) {
    const bytes = new Uint8Array(hex.length / 2);
    for (let i = 0; i < bytes.length; i += 1) bytes[i] = parseInt(hex.substr(2 * i, 2), 16);
    return bytes;
  }

  function hidOut(hex) {
    teleop.hidOut.push(hex);
    const bytes = hexToBytes(hex);
    hidChain = hidChain
      .then(() => hid.sendReport(bytes[0], bytes.slice(1)))
      .catch((err) => show(`Wii Remote write failed: ${err.message || err}`, true));
  }

  function onInputReport(event) {
    const data = new Uint8Array(event.data.buffer, event.data.byteOffset, event.data.byteLength);
    const report = new Uint8Array(data.length + 1);
    report[0] = event.reportId;
    report.set(data, 1);
    teleop.stats.hidReports += 1;
    if (ws && ws.readyState === WebSocket.OPEN) ws.send(report);
  }

  async function playWebHid() {
    if (!playerName()) return;
    if (!("hid" in navigator)) {
      show("This browser has no WebHID: use desktop Chrome or Edge 89+ (or play with a phone).", true);
      return;
    }
    try {
      const chosen = await navigator.hid.requestDevice({ filters: WII_FILTERS });
      if (!chosen.length) {
        show("No Wii Remote chosen. Pair it over Bluetooth first (press 1+2), then try again.", true);
        return;
      }
      hid = chosen[0];
      if (!hid.opened) await hid.open();
    } catch (err) {
      show(`Cannot open the Wii Remote: ${err.message || err}`, true);
      return;
    }
    hid.addEventListener("inputreport", onInputReport);
    navigator.hid.addEventListener("disconnect", (event) => {
      if (event.device === hid) {
        show("The Wii Remote disconnected; your finished episodes are saved.", true);
        if (ws) ws.close();
      }
    });
    startGame("webhid");
    try {
      await connect("webhid", { product: hid.productName || null });
    } catch (err) {
      show(String(err.message || err), true);
    }
  }

  $("play-phone").addEventListener("click", playPhone);
  $("play-webhid").addEventListener("click", playWebHid);
  tapButton("centre", "centre");
  holdButton("clutch", "clutch");
  tapButton("gain-up", "gain_up");
  tapButton("gain-down", "gain_down");
  $("end").addEventListener("click", () => send({ type: "button", name: "end", down: true }));
  $("finish").addEventListener("click", () => send({ type: "button", name: "finish", down: true }));
})();
