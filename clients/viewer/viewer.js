// gaitcast view: live skeletons from the `gaitcast view` bridge, drawn in 3D on a
// plain 2D canvas with our own perspective projection (no libraries).
//
// Messages (JSON, one per WebSocket message, from /ws): hello, meta (a subject's
// skeleton), pose (its local rotations and root motion), status. Forward
// kinematics follows wire protocol v1: Y up, metres, right-handed, quaternions
// (w, x, y, z); the root joint sits at root_position with the rotation
// yaw(heading) * rot[root]; joints above the root sit there with no rotation; every
// other joint: R = R[parent] * rot[j], P = P[parent] + R[parent] (offset[j]).
//
// For tests: window.gaitcastViewer = {frames, lastSeq, connected, rate}; the element
// #frames shows the number of poses drawn, #rate the stream's rate: its poses' seq
// against their t_sensor (the sensor's clock), never the page's clock or how many
// poses this page drew (a page that draws slowly, or a headless browser whose
// virtual clock runs ahead of the poses, still shows the daemon's true rate);
// #legend which colour is which side.
"use strict";

(function () {
  const STALE_MS = 2000;
  const TRAIL = 120;
  const RATE_WINDOW_S = 1.0;  // of sensor time
  const NEAR = 0.05;
  const FOV = 50 * Math.PI / 180;
  const DEFAULT_CAMERA = { yaw: 1.15, pitch: 0.2, distance: 3.6 };

  const viewer = { frames: 0, lastSeq: -1, connected: false, rate: 0 };
  window.gaitcastViewer = viewer;
  // For tests: each subject's last drawn pose message and its joints' world positions.
  viewer.snapshot = function () {
    const out = {};
    for (const s of subjects.values()) {
      if (s.drawnPose && s.world) out[s.id] = { pose: s.drawnPose, positions: s.world.positions };
    }
    return out;
  };

  const canvas = document.getElementById("scene");
  const ctx = canvas.getContext("2d");
  const framesEl = document.getElementById("frames");
  const rateEl = document.getElementById("rate");
  const connectionEl = document.getElementById("connection");
  const subjectsEl = document.getElementById("subjects");

  // subject id -> {meta, pose, drawnPose, status, received, card, trail, world, folded, side, rateWindow}
  const subjects = new Map();
  // target: the point it orbits (the subjects' mean root, smoothed); spread: how
  // far the farthest subject is from it (the camera backs off to keep all in view).
  const camera = { ...DEFAULT_CAMERA, target: null, spread: 0 };
  let redrawQueued = false;
  let lastFrameTime = performance.now();

  // --- quaternions (w, x, y, z) and vectors -------------------------------

  function qmul(a, b) {
    return [
      a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
      a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
      a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
      a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ];
  }

  function rotate(q, v) {
    // v + 2 w (u x v) + 2 u x (u x v), with u the vector part of q.
    const w = q[0], ux = q[1], uy = q[2], uz = q[3];
    const tx = 2 * (uy * v[2] - uz * v[1]);
    const ty = 2 * (uz * v[0] - ux * v[2]);
    const tz = 2 * (ux * v[1] - uy * v[0]);
    return [
      v[0] + w * tx + (uy * tz - uz * ty),
      v[1] + w * ty + (uz * tx - ux * tz),
      v[2] + w * tz + (ux * ty - uy * tx),
    ];
  }

  function yaw(h) { return [Math.cos(h / 2), 0, Math.sin(h / 2), 0]; }
  function sub3(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
  function dot3(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  function cross3(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
  function norm3(a) { const n = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / n, a[1] / n, a[2] / n]; }

  // --- skeletons and forward kinematics ------------------------------------

  function side(name) {
    if (/(_L$|^L_|\.L$|left)/i.test(name)) return "left";
    if (/(_R$|^R_|\.R$|right)/i.test(name)) return "right";
    return "centre";
  }

  function prepare(meta) {
    // Joints above the root (e.g. a static joint_Root over the Hips).
    const folded = new Array(meta.joints.length).fill(false);
    for (let j = meta.parents[meta.root]; j >= 0; j = meta.parents[j]) folded[j] = true;
    const feet = [-1, -1];
    meta.joints.forEach(function (name, j) {
      if (/foot|ankle/i.test(name)) {
        const s = side(name);
        if (s === "left" && feet[0] < 0) feet[0] = j;
        if (s === "right" && feet[1] < 0) feet[1] = j;
      }
    });
    const head = meta.joints.findIndex(function (name) { return /head/i.test(name); });
    return { folded: folded, sides: meta.joints.map(side), feet: feet, head: head };
  }

  function forwardKinematics(meta, info, pose) {
    const n = meta.joints.length, rot = pose.rot;
    const R = new Array(n), P = new Array(n);
    for (let j = 0; j < n; j++) {
      const local = [rot[4 * j], rot[4 * j + 1], rot[4 * j + 2], rot[4 * j + 3]];
      if (j === meta.root) {
        R[j] = qmul(yaw(pose.heading), local);
        P[j] = pose.root_position.slice();
      } else if (info.folded[j]) {
        R[j] = [1, 0, 0, 0];
        P[j] = pose.root_position.slice();
      } else {
        const p = meta.parents[j];
        if (p < 0) {  // a second top joint: leave it at its offset, unrotated
          R[j] = local;
          P[j] = meta.offsets[j].slice();
          continue;
        }
        R[j] = qmul(R[p], local);
        const d = rotate(R[p], meta.offsets[j]);
        P[j] = [P[p][0] + d[0], P[p][1] + d[1], P[p][2] + d[2]];
      }
    }
    return { rotations: R, positions: P };
  }

  // --- camera and projection -----------------------------------------------

  function makeView(width, height) {
    const t = camera.target || [0, 0.9, 0];
    const cp = Math.cos(camera.pitch), distance = camera.distance + 2 * camera.spread;
    const eye = [
      t[0] + distance * cp * Math.sin(camera.yaw),
      t[1] + distance * Math.sin(camera.pitch),
      t[2] + distance * cp * Math.cos(camera.yaw),
    ];
    const forward = norm3(sub3(t, eye));
    const right = norm3(cross3(forward, [0, 1, 0]));
    const up = cross3(right, forward);
    const focal = 0.5 * height / Math.tan(FOV / 2);
    return { eye: eye, forward: forward, right: right, up: up, focal: focal, cx: width / 2, cy: height / 2 };
  }

  function toCamera(view, p) {
    const d = sub3(p, view.eye);
    return [dot3(d, view.right), dot3(d, view.up), dot3(d, view.forward)];
  }

  function toScreen(view, c) {
    return [view.cx + view.focal * c[0] / c[2], view.cy - view.focal * c[1] / c[2], c[2]];
  }

  function project(view, p) {
    const c = toCamera(view, p);
    return c[2] > NEAR ? toScreen(view, c) : null;
  }

  function line(view, a, b) {
    // The segment a-b clipped at the near plane; false if wholly behind the camera.
    let ca = toCamera(view, a), cb = toCamera(view, b);
    if (ca[2] <= NEAR && cb[2] <= NEAR) return false;
    if (ca[2] <= NEAR || cb[2] <= NEAR) {
      const s = (NEAR - ca[2]) / (cb[2] - ca[2]);
      const m = [ca[0] + s * (cb[0] - ca[0]), ca[1] + s * (cb[1] - ca[1]), NEAR];
      if (ca[2] <= NEAR) ca = m; else cb = m;
    }
    const sa = toScreen(view, ca), sb = toScreen(view, cb);
    ctx.moveTo(sa[0], sa[1]);
    ctx.lineTo(sb[0], sb[1]);
    return true;
  }

  // --- drawing ----------------------------------------------------------------

  const COLOURS = { left: "#5aa9ff", right: "#ff9a4d", centre: "#e6e9ef" };
  // The legend's swatches take their colours from here: one definition.
  document.querySelectorAll("#legend [data-side]").forEach(function (swatch) {
    swatch.style.backgroundColor = COLOURS[swatch.dataset.side];
  });

  // One subject's stream rate, poses per second of its sensor's clock, over the
  // last RATE_WINDOW_S of t_sensor: seq counts the poses the page was not sent too.
  function streamRate(s) {
    const w = s.rateWindow, n = w.length;
    if (n < 2 || !(w[n - 1].t > w[0].t)) return 0;
    return (w[n - 1].seq - w[0].seq) / (w[n - 1].t - w[0].t);
  }

  function drawGrid(view) {
    const t = camera.target || [0, 0, 0];
    const cx = Math.round(t[0]), cz = Math.round(t[2]), r = 10;
    ctx.lineWidth = 1;
    for (let i = -r; i <= r; i++) {
      ctx.beginPath();
      line(view, [cx + i, 0, cz - r], [cx + i, 0, cz + r]);
      ctx.strokeStyle = (cx + i) % 5 === 0 ? "#323c4b" : "#232a35";
      ctx.stroke();
      ctx.beginPath();
      line(view, [cx - r, 0, cz + i], [cx + r, 0, cz + i]);
      ctx.strokeStyle = (cz + i) % 5 === 0 ? "#323c4b" : "#232a35";
      ctx.stroke();
    }
    // The world axes at the origin: +X red (left), +Z blue (forward).
    ctx.lineWidth = 2;
    ctx.beginPath(); line(view, [0, 0, 0], [0.5, 0, 0]); ctx.strokeStyle = "#a04040"; ctx.stroke();
    ctx.beginPath(); line(view, [0, 0, 0], [0, 0, 0.5]); ctx.strokeStyle = "#4060b0"; ctx.stroke();
  }

  function drawSubject(view, s, stale) {
    const meta = s.meta, world = s.world, P = world.positions;
    ctx.globalAlpha = stale ? 0.35 : 1.0;
    // Trail of the root on the floor.
    if (s.trail.length > 1) {
      ctx.beginPath();
      for (let i = 1; i < s.trail.length; i++) line(view, s.trail[i - 1], s.trail[i]);
      ctx.strokeStyle = "#3b4a5e";
      ctx.lineWidth = 2;
      ctx.stroke();
    }
    // Shadow: the bones flattened onto the floor.
    ctx.beginPath();
    for (let j = 0; j < P.length; j++) {
      const p = meta.parents[j];
      if (p < 0 || s.info.folded[p]) continue;
      line(view, [P[p][0], 0, P[p][2]], [P[j][0], 0, P[j][2]]);
    }
    ctx.strokeStyle = "rgba(0, 0, 0, 0.45)";
    ctx.lineWidth = 4;
    ctx.stroke();
    // Foot contacts: a ring on the floor under each foot in contact.
    const contacts = s.pose.contacts || [0, 0];
    for (let k = 0; k < 2; k++) {
      const f = s.info.feet[k];
      if (f < 0 || !(contacts[k] > 0.5)) continue;
      const c = project(view, [P[f][0], 0, P[f][2]]);
      if (!c) continue;
      ctx.beginPath();
      ctx.ellipse(c[0], c[1], 0.1 * view.focal / c[2], 0.04 * view.focal / c[2], 0, 0, 2 * Math.PI);
      ctx.strokeStyle = "#ffd27a";
      ctx.lineWidth = 2;
      ctx.stroke();
    }
    // Bones, back to front so nearer limbs cover farther ones.
    const bones = [];
    for (let j = 0; j < P.length; j++) {
      const p = meta.parents[j];
      if (p < 0 || s.info.folded[p]) continue;
      const depth = (toCamera(view, P[p])[2] + toCamera(view, P[j])[2]) / 2;
      bones.push([depth, p, j]);
    }
    bones.sort(function (a, b) { return b[0] - a[0]; });
    ctx.lineCap = "round";
    for (const bone of bones) {
      const p = bone[1], j = bone[2];
      ctx.beginPath();
      if (!line(view, P[p], P[j])) continue;
      ctx.strokeStyle = COLOURS[s.info.sides[j]];
      ctx.lineWidth = Math.max(2, 0.035 * view.focal / Math.max(bone[0], NEAR));
      ctx.stroke();
    }
    // Joints.
    for (let j = 0; j < P.length; j++) {
      if (s.info.folded[j]) continue;
      const c = project(view, P[j]);
      if (!c) continue;
      ctx.beginPath();
      ctx.arc(c[0], c[1], Math.max(2, 0.025 * view.focal / c[2]), 0, 2 * Math.PI);
      ctx.fillStyle = "#ffffff";
      ctx.fill();
    }
    // Head: a circle above the head joint, and the subject's name over it.
    if (s.info.head >= 0) {
      const h = s.info.head;
      const centre = P[h].map(function (v, i) { return v + rotate(world.rotations[h], [0, 0.09, 0])[i]; });
      const c = project(view, centre);
      if (c) {
        ctx.beginPath();
        ctx.arc(c[0], c[1], 0.1 * view.focal / c[2], 0, 2 * Math.PI);
        ctx.strokeStyle = COLOURS.centre;
        ctx.lineWidth = Math.max(2, 0.02 * view.focal / c[2]);
        ctx.stroke();
        const label = project(view, [centre[0], centre[1] + 0.3, centre[2]]);
        if (label) {
          ctx.fillStyle = "#9aa4b2";
          ctx.font = "13px 'DejaVu Sans', Arial, sans-serif";
          ctx.textAlign = "center";
          ctx.fillText(meta.subject, label[0], label[1]);
        }
      }
    }
    ctx.globalAlpha = 1.0;
  }

  function updateCamera(live, dt) {
    if (!live.length) return;
    let x = 0, y = 0, z = 0;
    for (const s of live) { x += s.pose.root_position[0]; y += s.pose.root_position[1]; z += s.pose.root_position[2]; }
    const goal = [x / live.length, y / live.length, z / live.length];
    let spread = 0;
    for (const s of live) {
      const r = s.pose.root_position;
      spread = Math.max(spread, Math.hypot(r[0] - goal[0], r[2] - goal[2]));
    }
    if (!camera.target) { camera.target = goal; camera.spread = spread; return; }
    const k = Math.min(1, dt * 4), ky = Math.min(1, dt * 1);  // height follows slowly: no bobbing
    camera.spread += (spread - camera.spread) * Math.min(1, dt * 2);
    camera.target = [
      camera.target[0] + (goal[0] - camera.target[0]) * k,
      camera.target[1] + (goal[1] - camera.target[1]) * ky,
      camera.target[2] + (goal[2] - camera.target[2]) * k,
    ];
  }

  function draw(now) {
    redrawQueued = false;
    const dt = Math.min(0.5, (now - lastFrameTime) / 1000);
    lastFrameTime = now;
    const dpr = window.devicePixelRatio || 1;
    const width = Math.round(canvas.clientWidth * dpr), height = Math.round(canvas.clientHeight * dpr);
    if (canvas.width !== width || canvas.height !== height) { canvas.width = width; canvas.height = height; }
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#12161d";
    ctx.fillRect(0, 0, width, height);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);

    const wall = Date.now();
    const ready = [];
    for (const s of subjects.values()) {
      if (!s.meta || !s.pose) continue;
      if (s.pose !== s.drawnPose) {
        s.world = forwardKinematics(s.meta, s.info, s.pose);
        const r = s.pose.root_position;
        s.trail.push([r[0], 0, r[2]]);
        if (s.trail.length > TRAIL) s.trail.shift();
      }
      ready.push(s);
    }
    const live = ready.filter(function (s) { return wall - s.received < STALE_MS; });
    updateCamera(live.length ? live : ready, dt);
    const view = makeView(canvas.clientWidth, canvas.clientHeight);
    drawGrid(view);
    for (const s of ready) drawSubject(view, s, wall - s.received >= STALE_MS);

    // Count the poses drawn (a pose replaced before a repaint was never drawn).
    for (const s of ready) {
      if (s.pose !== s.drawnPose) {
        s.drawnPose = s.pose;
        viewer.frames += 1;
        viewer.lastSeq = s.pose.seq;
      }
    }
    let rate = 0;
    for (const s of live) rate += streamRate(s);
    viewer.rate = rate;
    framesEl.textContent = String(viewer.frames);
    rateEl.textContent = rate.toFixed(rate >= 10 ? 0 : 1);
    updateCards(wall);
  }

  function requestDraw() {
    if (!redrawQueued) { redrawQueued = true; window.requestAnimationFrame(draw); }
  }

  // --- the overlay --------------------------------------------------------------

  function el(tag, cls, text) {
    const e = document.createElement(tag);
    if (cls) e.className = cls;
    if (text !== undefined) e.textContent = text;
    return e;
  }

  function card(subject) {
    const root = el("div", "subject");
    root.dataset.subject = subject;
    const parts = {
      root: root,
      name: el("div", "name", subject),
      phase: el("div", "phase", "-"),
      bar: el("div", "bar"),
      fill: el("div", "fill"),
      row1: el("div", "row"),
      confidence: el("span", "confidence", "confidence -"),
      contactL: el("span", "contact", "L"),
      contactR: el("span", "contact", "R"),
      row2: el("div", "row"),
      seq: el("span", "seq", ""),
      state: el("div", "row state", ""),
    };
    parts.bar.appendChild(parts.fill);
    parts.row1.append(parts.contactL, parts.contactR, parts.confidence);
    parts.row2.append(parts.seq);
    root.append(parts.name, parts.phase, parts.bar, parts.row1, parts.row2, parts.state);
    const waiting = subjectsEl.querySelector(".waiting");
    if (waiting) waiting.remove();
    subjectsEl.appendChild(root);
    return parts;
  }

  function updateCards(wall) {
    for (const s of subjects.values()) {
      if (!s.card) s.card = card(s.id);
      const c = s.card, pose = s.pose;
      const stale = !pose || wall - s.received >= STALE_MS;
      c.root.classList.toggle("stale", stale);
      if (pose) {
        c.phase.textContent = pose.phase_name;
        const conf = Math.max(0, Math.min(1, pose.confidence));
        c.fill.style.width = (100 * conf).toFixed(0) + "%";
        c.fill.classList.toggle("low", conf < 0.3);
        c.confidence.textContent = "confidence " + conf.toFixed(2);
        c.contactL.classList.toggle("on", pose.contacts[0] > 0.5);
        c.contactR.classList.toggle("on", pose.contacts[1] > 0.5);
        c.seq.textContent = "seq " + pose.seq + (s.missed ? " · missed " + s.missed : "");
      }
      let state = stale ? "no data" : "";
      if (s.status) state = (stale ? "no data · " : "") + s.status.state + " · " + s.status.output_rate_hz.toFixed(1) + " Hz";
      if (s.status && s.status.last_error) state += " · " + s.status.last_error;
      c.state.textContent = state;
    }
  }

  // --- messages -------------------------------------------------------------

  function entry(id) {
    let s = subjects.get(id);
    if (!s) {
      s = { id: id, meta: null, info: null, pose: null, drawnPose: null, status: null, received: 0, missed: 0, card: null, trail: [], world: null, rateWindow: [] };
      subjects.set(id, s);
    }
    return s;
  }

  function onMessage(msg) {
    if (msg.type === "meta") {
      const s = entry(msg.subject);
      const changed = !s.meta || s.meta.joints.length !== msg.joints.length;
      s.meta = msg;
      s.info = prepare(msg);
      if (changed) { s.pose = null; s.drawnPose = null; }
    } else if (msg.type === "pose") {
      const s = subjects.get(msg.subject);
      if (!s || !s.meta || msg.rot.length !== 4 * s.meta.joints.length) return;
      if (s.pose && s.pose.session !== msg.session) s.trail = [];
      // A new session, or a sensor clock that restarted, begins a new rate window.
      if (s.pose && (s.pose.session !== msg.session || msg.seq < s.pose.seq || msg.t_sensor < s.pose.t_sensor)) s.rateWindow = [];
      s.rateWindow.push({ t: msg.t_sensor, seq: msg.seq });
      while (s.rateWindow.length > 2 && msg.t_sensor - s.rateWindow[0].t > RATE_WINDOW_S + 1e-6) s.rateWindow.shift();
      s.pose = msg;
      s.received = Date.now();
      s.missed += msg.missed || 0;
      requestDraw();
    } else if (msg.type === "status") {
      entry(msg.subject).status = msg;
    }
  }

  // --- the WebSocket, reconnected whenever it drops ------------------------------

  let retryMs = 250;

  function setConnected(on) {
    viewer.connected = on;
    connectionEl.textContent = on ? "live" : "reconnecting";
    connectionEl.className = on ? "on" : "off";
  }

  function connect() {
    const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws";
    let ws;
    try {
      ws = new WebSocket(url);
    } catch (e) {
      window.setTimeout(connect, retryMs);
      return;
    }
    ws.onopen = function () { retryMs = 250; setConnected(true); };
    ws.onmessage = function (event) {
      let msg;
      try { msg = JSON.parse(event.data); } catch (e) { return; }
      onMessage(msg);
    };
    ws.onclose = function () {
      setConnected(false);
      window.setTimeout(connect, retryMs);
      retryMs = Math.min(3000, retryMs * 2);
    };
    ws.onerror = function () { ws.close(); };
  }

  // --- orbit by mouse ----------------------------------------------------------------

  let drag = null;
  canvas.addEventListener("pointerdown", function (e) {
    drag = { x: e.clientX, y: e.clientY };
    canvas.setPointerCapture(e.pointerId);
    canvas.classList.add("dragging");
  });
  canvas.addEventListener("pointermove", function (e) {
    if (!drag) return;
    camera.yaw -= (e.clientX - drag.x) * 0.008;
    camera.pitch = Math.max(-0.05, Math.min(1.4, camera.pitch + (e.clientY - drag.y) * 0.008));
    drag = { x: e.clientX, y: e.clientY };
    requestDraw();
  });
  function endDrag() { drag = null; canvas.classList.remove("dragging"); }
  canvas.addEventListener("pointerup", endDrag);
  canvas.addEventListener("pointercancel", endDrag);
  canvas.addEventListener("wheel", function (e) {
    e.preventDefault();
    camera.distance = Math.max(1.2, Math.min(30, camera.distance * Math.exp(e.deltaY * 0.001)));
    requestDraw();
  }, { passive: false });
  canvas.addEventListener("dblclick", function () {
    camera.yaw = DEFAULT_CAMERA.yaw; camera.pitch = DEFAULT_CAMERA.pitch; camera.distance = DEFAULT_CAMERA.distance;
    requestDraw();
  });
  window.addEventListener("resize", requestDraw);
  // Keep the overlay's "no data" and the camera moving when no pose arrives.
  window.setInterval(requestDraw, 500);

  setConnected(false);
  connectionEl.textContent = "connecting";
  requestDraw();
  connect();
})();
