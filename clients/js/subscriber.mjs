#!/usr/bin/env node
// gaitcast example subscriber for Node.js.
//
// A gaitcast daemon turns one IMU on a shin into a full-body pose, 30 times a
// second, and publishes it on a ZeroMQ PUB socket. This script connects to
// it, decodes the messages and prints one line per pose frame.
//
//   node subscriber.mjs [--endpoint tcp://127.0.0.1:5555] [--subject ped07]
//                       [--count N] [--json]
//
// The wire protocol (v1) in four lines -- the full text is protocol/SPEC.md:
//   * every message is two ZeroMQ frames: a topic "gaitcast/<subject>/<kind>"
//     (kind: meta, pose, imu, status) and a msgpack map with string keys;
//   * every map has "v": 1; another version, or anything undecodable, is
//     counted as bad and skipped (a client never crashes on input);
//   * "meta" (sent when you subscribe, then once a second) carries the
//     skeleton: joint names, parents, rest offsets, and the phase names;
//   * arrays of numbers (a pose's "rot", "posterior") are msgpack *bin* values
//     holding little-endian float32s.
//
// Gaps: each pose has a "seq" counting frames of one daemon run ("session").
// A jump in seq means frames were lost (network, a slow reader); a new session
// means the daemon restarted, which is not a gap.

import { decode } from "@msgpack/msgpack";
import * as zmq from "zeromq";

// --- command line ---------------------------------------------------------

const USAGE = `usage: node subscriber.mjs [--endpoint URL] [--subject ID] [--count N] [--json]
  --endpoint URL  daemon to connect to (default tcp://127.0.0.1:5555)
  --subject ID    only this subject's messages (default: every subject)
  --count N       exit 0 after N pose frames (default: run until Ctrl-C)
  --json          one JSON object per line instead of text`;

function parseArgs(argv) {
  const opts = { endpoint: "tcp://127.0.0.1:5555", subject: null, count: Infinity, json: false };
  for (let i = 0; i < argv.length; i++) {
    const arg = argv[i];
    const value = () => {
      if (i + 1 >= argv.length) fail(`${arg} needs a value`);
      return argv[++i];
    };
    if (arg === "--endpoint") opts.endpoint = value();
    else if (arg === "--subject") opts.subject = value();
    else if (arg === "--count") opts.count = Number(value());
    else if (arg === "--json") opts.json = true;
    else if (arg === "-h" || arg === "--help") {
      console.log(USAGE);
      process.exit(0);
    } else fail(`unknown argument ${arg}`);
  }
  if (!(opts.count > 0 && Number.isInteger(opts.count) || opts.count === Infinity)) fail("--count must be a positive integer");
  if (opts.subject !== null && !SUBJECT.test(opts.subject)) fail(`bad subject id ${opts.subject}`);
  return opts;
}

function fail(message) {
  console.error(`subscriber: ${message}\n${USAGE}`);
  process.exit(2);
}

// --- decoding one message -------------------------------------------------

const VERSION = 1;
const ROOT = "gaitcast/";
const SUBJECT = /^[A-Za-z0-9_.-]{1,64}$/;
// Fields a message of each kind must have; any other field is optional (new
// optional fields may appear in later daemons: ignore what you don't know).
const REQUIRED = {
  meta: ["v", "subject", "session", "rate_hz", "joints", "parents", "offsets", "phases"],
  pose: ["v", "seq", "rot"],
  imu: ["v", "seq", "features"],
  status: ["v", "state"],
};

/** A message this client cannot use; counted as "bad" and skipped. */
class BadMessage extends Error {}

/**
 * Decode the frames of one ZeroMQ message into {subject, kind, fields}.
 * Throws BadMessage on anything that is not a valid v1 message.
 */
function decodeMessage(frames) {
  if (frames.length !== 2) throw new BadMessage(`message of ${frames.length} frames (v1 has 2: topic, payload)`);
  const topic = frames[0].toString("latin1");
  const parts = topic.startsWith(ROOT) ? topic.slice(ROOT.length).split("/") : [];
  if (parts.length !== 2 || !SUBJECT.test(parts[0]) || !Object.hasOwn(REQUIRED, parts[1])) {
    throw new BadMessage(`topic ${JSON.stringify(topic.slice(0, 80))} is not gaitcast/<subject>/<kind>`);
  }
  const [subject, kind] = parts;
  let fields;
  try {
    // 64-bit integers (the ns timestamps: 1.8e18 > 2^53) as BigInt, exact; a
    // plain decode would round them to a double (a few hundred ns off).
    fields = decode(frames[1], { useBigInt64: true }); // throws on garbage, truncation or trailing bytes
  } catch (e) {
    throw new BadMessage(`${kind} payload is not msgpack: ${e.message}`);
  }
  if (fields === null || typeof fields !== "object" || Array.isArray(fields) || fields instanceof Uint8Array) {
    throw new BadMessage(`${kind} payload is not a map`);
  }
  if (fields.v !== VERSION) throw new BadMessage(`${kind} message of version ${JSON.stringify(fields.v)} (this client reads ${VERSION})`);
  const missing = REQUIRED[kind].filter((k) => !Object.hasOwn(fields, k));
  if (missing.length) throw new BadMessage(`${kind} message without ${missing.join(", ")}`);
  return { subject, kind, fields };
}

/**
 * The float32 values packed in a msgpack bin field, as a Float32Array.
 *
 * msgpack-js hands a bin value over as a Uint8Array *view into the received
 * frame*, at whatever byte offset it sat in the payload. `new Float32Array(
 * bin.buffer, bin.byteOffset, n)` would throw when that offset is not a
 * multiple of 4 (it usually is not), and would read the whole underlying
 * buffer if you forgot the offset. So copy through a DataView, which reads
 * unaligned little-endian floats on any host.
 */
function floats(bin, what) {
  if (!(bin instanceof Uint8Array)) throw new BadMessage(`${what} is not a bin value`);
  if (bin.byteLength % 4) throw new BadMessage(`${what} of ${bin.byteLength} bytes (not a multiple of 4)`);
  const view = new DataView(bin.buffer, bin.byteOffset, bin.byteLength);
  const out = new Float32Array(bin.byteLength / 4);
  for (let i = 0; i < out.length; i++) out[i] = view.getFloat32(4 * i, true);
  return out;
}

/** The skeleton a meta message describes (throws BadMessage if inconsistent). */
function skeletonOf(meta) {
  const { joints, parents, offsets, phases } = meta;
  const strings = (a) => Array.isArray(a) && a.every((x) => typeof x === "string");
  const ok =
    strings(joints) && strings(phases) && Array.isArray(parents) && Array.isArray(offsets) &&
    joints.length > 0 && joints.length === parents.length && joints.length === offsets.length &&
    parents.every((p, i) => Number.isInteger(p) && p >= -1 && p < i) &&
    offsets.every((o) => Array.isArray(o) && o.length === 3);
  if (!ok) throw new BadMessage("meta: joints, parents, offsets and phases disagree");
  const root = meta.root ?? 0;
  if (!Number.isInteger(root) || root < 0 || root >= joints.length) throw new BadMessage(`meta: root ${root} out of range`);
  const humanoid = meta.humanoid ?? [];  // added in v1 with the canonical body: absent from older daemons
  if (!strings(humanoid) || (humanoid.length && humanoid.length !== joints.length)) throw new BadMessage("meta: humanoid names disagree with joints");
  return {
    session: meta.session,
    joints,          // joint names, e.g. "hips", "leftUpperLeg" (the canonical body)
    humanoid,        // per joint its VRM 1.0 humanoid bone ("" none; [] from older daemons)
    parents,         // parent index of each joint, -1 for the top one
    offsets,         // rest offset [x, y, z] from the parent, metres
    root,            // the joint the root motion moves (the hips)
    phases,          // gait phase names; a pose's "phase" indexes this list
    rateHz: meta.rate_hz,
  };
}

// --- per-subject state: skeleton and sequence tracking ----------------------

const counters = { messages: 0, frames: 0, gaps: 0, missed: 0, bad: 0, beforeMeta: 0, duplicates: 0, restarts: 0 };
const sources = new Map(); // subject -> { skeleton, session, lastSeq }
let lastError = "";

/**
 * Handle one received message; returns a decoded pose frame, or null for
 * anything else (meta, imu, status, skipped messages).
 */
function handle(frames, opts) {
  counters.messages++;
  try {
    const { subject, kind, fields } = decodeMessage(frames);
    let src = sources.get(subject);
    if (!src) sources.set(subject, (src = { skeleton: null, session: "", lastSeq: -1 }));
    if (kind === "meta") {
      const skeleton = skeletonOf(fields);
      const changed = !src.skeleton || src.skeleton.session !== skeleton.session || src.skeleton.joints.length !== skeleton.joints.length;
      src.skeleton = skeleton;
      if (changed) printMeta(subject, skeleton, opts);
      return null;
    }
    if (kind !== "pose") return null; // imu and status: not used here
    // A pose can beat its daemon's meta by a frame or two (at the start, and after
    // a restart, when the skeleton we hold is the previous run's): skip it. A pose
    // without a session (an older daemon) goes with the skeleton we have.
    const session = typeof fields.session === "string" ? fields.session : "";
    if (!src.skeleton || (session && session !== src.skeleton.session)) {
      counters.beforeMeta++;
      return null;
    }
    return pose(subject, fields, src);
  } catch (e) {
    // Input never ends the stream. A BadMessage is input this client rejects on
    // purpose; anything else is input it did not foresee: skip that too, but say so.
    const why = e instanceof BadMessage ? e.message : `unexpected ${e.name}: ${e.message}`;
    counters.bad++;
    if (why !== lastError) console.error(`subscriber: skipped a message: ${why}`);
    lastError = why;
    return null;
  }
}

function pose(subject, f, src) {
  const { skeleton } = src;
  const seq = f.seq;
  if (!Number.isSafeInteger(seq) || seq < 0) throw new BadMessage(`pose of ${subject}: seq ${seq} is not a non-negative integer`);
  const rotations = floats(f.rot, "rot");
  if (rotations.length !== 4 * skeleton.joints.length) {
    throw new BadMessage(`pose of ${subject}: rot of ${f.rot.byteLength} bytes, ${16 * skeleton.joints.length} expected for ${skeleton.joints.length} joints`);
  }
  // Sequence tracking per (subject, session).
  const session = typeof f.session === "string" ? f.session : "";
  if (session !== src.session) {
    if (src.session) counters.restarts++; // the daemon restarted: a new sequence, not a gap
    src.session = session;
    src.lastSeq = seq - 1;
  }
  if (seq <= src.lastSeq) { // the same frame twice (two endpoints) or out of order
    counters.duplicates++;
    return null;
  }
  const missed = seq - src.lastSeq - 1;
  src.lastSeq = seq;
  if (missed) {
    counters.gaps++;
    counters.missed += missed;
  }
  counters.frames++;
  const phase = Number.isInteger(f.phase) ? f.phase : -1;
  return {
    subject,
    session,
    seq,
    missed,                                   // frames lost just before this one
    phase,                                    // index into the meta's phases, -1 unknown
    phaseName: skeleton.phases[phase] ?? "?",
    confidence: num(f.confidence, 0),         // 0..1, how well the model explains the input
    flags: Number.isInteger(f.flags) ? f.flags : 0, // 1 no samples, 2 low confidence, 4 reset
    rootPosition: vec(f.root_position, 3),    // hips position [x, y, z], metres, Y up
    heading: num(f.heading, 0),               // yaw about +Y, radians
    contacts: vec(f.contacts, 2),             // left, right foot contact probability
    tCaptureNs: ns(f.t_capture_ns),           // wall clock ns, a BigInt (exact; 0n if absent)
    tSampleNs: ns(f.t_sample_ns),             // the frame's instant, wall clock ns through the sensor-clock map (0n if absent)
    rotations,                                // Float32Array, 4 per joint: w, x, y, z (local)
    posterior: f.posterior instanceof Uint8Array ? floats(f.posterior, "posterior") : new Float32Array(0),
    skeleton,
  };
}

const num = (x, dflt) => (typeof x === "number" ? x : dflt);
// A timestamp in ns as a BigInt, whichever way msgpack encoded it (small values
// come as plain numbers, 64-bit ones as BigInt).
const ns = (x) => (typeof x === "bigint" ? x : Number.isInteger(x) ? BigInt(x) : 0n);
const vec = (x, n) => (Array.isArray(x) && x.length === n && x.every((v) => typeof v === "number") ? x : new Array(n).fill(0));

// --- output ---------------------------------------------------------------

function printMeta(subject, sk, opts) {
  if (opts.json) {
    console.log(JSON.stringify({ kind: "meta", subject, session: sk.session, rate_hz: sk.rateHz, root: sk.root, joints: sk.joints, humanoid: sk.humanoid, parents: sk.parents, phases: sk.phases }));
  } else {
    console.log(`${subject}: session ${sk.session}, ${sk.joints.length} joints, ${sk.rateHz} Hz, phases ${sk.phases.join(" ")}`);
  }
}

function printFrame(fr, opts) {
  if (opts.json) {
    const rot = [];
    for (let j = 0; j < fr.rotations.length; j += 4) rot.push(Array.from(fr.rotations.subarray(j, j + 4)));
    console.log(JSON.stringify({
      kind: "pose", subject: fr.subject, session: fr.session, seq: fr.seq, missed: fr.missed,
      phase: fr.phase, phase_name: fr.phaseName, confidence: fr.confidence, flags: fr.flags,
      // JSON has no 64-bit integers either: the timestamps as decimal strings, exact.
      root_position: fr.rootPosition, heading: fr.heading, contacts: fr.contacts, t_capture_ns: String(fr.tCaptureNs),
      t_sample_ns: String(fr.tSampleNs),
      latency_ms: fr.tCaptureNs ? Number(BigInt(Date.now()) * 1000000n - fr.tCaptureNs) / 1e6 : null, rotations: rot,
    }));
    return;
  }
  const [x, y, z] = fr.rootPosition.map((v) => v.toFixed(3));
  const hips = Array.from(fr.rotations.subarray(4 * fr.skeleton.root, 4 * fr.skeleton.root + 4), (v) => v.toFixed(3));
  const gap = fr.missed ? `  (missed ${fr.missed})` : "";
  console.log(
    `${fr.subject} #${fr.seq}  ${fr.phaseName.padEnd(18)} conf ${fr.confidence.toFixed(2)}  ` +
      `root (${x}, ${y}, ${z})  hips wxyz (${hips.join(", ")})  ${fr.skeleton.joints.length} joints${gap}`,
  );
}

function summary() {
  const c = counters;
  return `frames ${c.frames}, gaps ${c.gaps} (${c.missed} frames missed), bad ${c.bad}, ` +
    `before meta ${c.beforeMeta}, duplicates ${c.duplicates}, restarts ${c.restarts}, messages ${c.messages}`;
}

// --- main loop --------------------------------------------------------------

async function main() {
  const opts = parseArgs(process.argv.slice(2));
  const sock = new zmq.Subscriber({
    linger: 0,
    receiveHighWaterMark: 1000, // a reader that falls behind sees gaps; the daemon never waits
    reconnectInterval: 100,     // ZeroMQ reconnects by itself if the daemon restarts
    reconnectMaxInterval: 2000,
  });
  try {
    sock.connect(opts.endpoint); // returns at once; ZeroMQ connects (and reconnects) in the background
  } catch (e) {
    fail(`cannot connect to ${opts.endpoint}: ${e.message}`);
  }
  sock.subscribe(opts.subject ? `${ROOT}${opts.subject}/` : ROOT); // prefix match on the topic frame

  const stop = () => {
    console.error(`subscriber: ${summary()}`);
    sock.close();
    process.exit(0);
  };
  process.on("SIGINT", stop);
  process.on("SIGTERM", stop);

  // A Subscriber is an async iterable of messages, each an array of Buffers.
  for await (const frames of sock) {
    const fr = handle(frames, opts);
    if (!fr) continue;
    printFrame(fr, opts);
    if (counters.frames >= opts.count) break;
  }
  sock.close();
  // stdout may be a pipe: let it drain before the summary and exit.
  process.stdout.write("", () => {
    console.error(`subscriber: ${summary()}`);
    process.exit(0);
  });
}

main().catch((e) => {
  console.error(`subscriber: ${e.stack || e}`);
  process.exit(1);
});
