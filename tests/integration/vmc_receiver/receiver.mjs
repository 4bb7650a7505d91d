// A VMC (OSC over UDP) receiver that shares no code with gaitcast: the npm `osc`
// package decodes, this prints one JSON line per bundle on stdout:
//   {"t": ..., "ok": [...], "root": [px, py, pz, qx, qy, qz, qw], "bones": {"Hips": [...], ...}}
// The first line is {"listening": PORT}. Exits --seconds S (default 10) after the
// first bundle, or 60 s after starting if none comes.
import osc from "osc";

const args = process.argv.slice(2);
const seconds = Number(args[args.indexOf("--seconds") + 1] || 10);
const port = new osc.UDPPort({ localAddress: "127.0.0.1", localPort: 0, metadata: false });
let bundles = 0, stray = 0;

function finish() {
  console.error(`receiver: ${bundles} bundles, ${stray} messages outside bundles`);
  port.close();
  process.exit(0);
}

port.on("ready", () => {
  console.log(JSON.stringify({ listening: port.socket.address().port }));
  setTimeout(finish, 60_000);
});

port.on("bundle", (bundle) => {
  if (bundles++ === 0) setTimeout(finish, seconds * 1000);
  const out = { bones: {}, order: [] };
  for (const m of bundle.packets) {
    if (m.address === "/VMC/Ext/OK") out.ok = m.args;
    else if (m.address === "/VMC/Ext/T") out.t = m.args[0];
    else if (m.address === "/VMC/Ext/Root/Pos") out.root = m.args.slice(1);
    else if (m.address === "/VMC/Ext/Bone/Pos") { out.bones[m.args[0]] = m.args.slice(1); out.order.push(m.args[0]); }
  }
  console.log(JSON.stringify(out));
});

port.on("message", (m, timeTag, info) => { if (!timeTag) stray++; });
port.on("error", (e) => console.error(`receiver: ${e.message}`));
port.open();
