//! `lf rollout --live`: a WebSocket client on localhost speaking the Foxglove WebSocket
//! protocol gets the run's frames while it goes on, and the MCAP file is the same, byte
//! for byte, as without `--live`.
//!
//! The protocol is `foxglove.websocket.v1` under the name the Foxglove SDK's server
//! negotiates, `foxglove.sdk.v1` (the same messages; the server answers 400 to a client
//! offering only the old name): JSON `serverInfo` and `advertise`, a JSON `subscribe`,
//! then binary `messageData` (opcode 1, subscription id, log time, payload).

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use lf_data::pointcloud::PointCloud;
use serde_json::{Value, json};
use tungstenite::Message;
use tungstenite::client::IntoClientRequest;

/// Enough frames (about 0.05 s each on the software adapter) that the client connects and
/// subscribes while the run goes on.
const FRAMES: u32 = 40;
const SUBPROTOCOL: &str = "foxglove.sdk.v1";

fn workspace(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

fn scene_path() -> PathBuf {
    workspace("assets/scenes/example_small.json")
}

struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("lf-cli-live-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

fn rollout(out: &Path, live: Option<&str>) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lf"));
    cmd.arg("rollout")
        .arg("--scene")
        .arg(scene_path())
        .arg("--model")
        .arg(workspace("assets/models/cconv_small.safetensors"))
        .args(["--frames", &FRAMES.to_string()])
        .arg("--out")
        .arg(out);
    if let Some(addr) = live {
        cmd.args(["--live", addr]);
    }
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        cmd.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    cmd
}

fn run_to_end(mut cmd: Command) -> String {
    let run = cmd.output().expect("running lf");
    let stderr = String::from_utf8_lossy(&run.stderr).into_owned();
    assert!(run.status.success(), "lf rollout failed:\n{stderr}");
    stderr
}

/// Starts a `--live` rollout; returns it, the `ws://` address it printed, and its stderr.
fn start_live(out: &Path) -> (Child, String, mpsc::Receiver<String>) {
    let mut child = rollout(out, Some("127.0.0.1:0"))
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .expect("starting lf");
    let (tx, rx) = mpsc::channel();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut seen = Vec::new();
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let line = rx.recv_timeout(left).unwrap_or_else(|_| {
            let _ = child.kill();
            panic!(
                "no `live:` line from lf; stderr so far:\n{}",
                seen.join("\n")
            )
        });
        if let Some(i) = line.find("ws://") {
            // "live: streaming to ws://127.0.0.1:PORT: open Foxglove → ..."
            let url: String = line[i..]
                .chars()
                .take_while(|c| !c.is_whitespace())
                .collect();
            let url = url.trim_end_matches(':').to_string();
            assert!(
                line.contains("Open connection") && line.contains("Foxglove WebSocket"),
                "the line says how to connect: {line}"
            );
            return (child, url, rx);
        }
        seen.push(line);
    }
}

/// One `messageData` frame: opcode 1, subscription id, log time, payload.
fn message_data(b: &[u8]) -> (u32, u64, &[u8]) {
    assert!(b.len() >= 13, "messageData of {} bytes", b.len());
    assert_eq!(b[0], 1, "binary opcode 1 (messageData)");
    let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
    let time = u64::from_le_bytes(b[5..13].try_into().unwrap());
    (sub, time, &b[13..])
}

#[test]
fn a_foxglove_client_receives_the_frames_and_the_file_is_unchanged() {
    let dir = Scratch::new("rollout");
    let scene = lf_scene::Scene::load(scene_path()).expect("scene");
    let (fluid_n, boundary_n) = (scene.initial_fluid().len(), scene.boundary().len());

    let live_out = dir.0.join("live.mcap");
    let (mut child, url, stderr) = start_live(&live_out);
    let addr = url.trim_start_matches("ws://").to_string();
    let stream = TcpStream::connect(&addr).expect("connecting to the live server");
    stream
        .set_read_timeout(Some(Duration::from_secs(60)))
        .unwrap();
    let mut request = url.as_str().into_client_request().unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", SUBPROTOCOL.parse().unwrap());
    let (mut ws, response) = tungstenite::client(request, stream).expect("WebSocket handshake");
    assert_eq!(
        response.headers()["sec-websocket-protocol"],
        SUBPROTOCOL,
        "the server speaks the Foxglove WebSocket protocol"
    );

    let mut server_info = false;
    // subscription id → topic
    let mut subscribed: BTreeMap<u32, String> = BTreeMap::new();
    // topic → (log time, point count) of each frame received
    let mut frames: BTreeMap<String, Vec<(u64, usize)>> = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(180);
    let enough = |f: &BTreeMap<String, Vec<(u64, usize)>>| {
        f.get("/boundary").is_some_and(|b| !b.is_empty())
            && f.get("/fluid").is_some_and(|v| v.len() >= 3)
    };
    while !enough(&frames) && Instant::now() < deadline {
        let msg = match ws.read() {
            Ok(m) => m,
            // The run ended (the server went with it) before enough frames came.
            Err(e) => panic!("connection ended: {e}; received {frames:?}"),
        };
        match msg {
            Message::Text(text) => {
                let v: Value = serde_json::from_str(&text).unwrap();
                match v["op"].as_str() {
                    Some("serverInfo") => server_info = true,
                    Some("advertise") => {
                        for c in v["channels"].as_array().unwrap() {
                            let topic = c["topic"].as_str().unwrap().to_string();
                            assert_eq!(c["encoding"], "protobuf", "{c}");
                            assert_eq!(c["schemaName"], "foxglove.PointCloud", "{c}");
                            let id = subscribed.len() as u32 + 1;
                            let sub = json!({"op": "subscribe", "subscriptions": [
                                {"id": id, "channelId": c["id"]}
                            ]});
                            ws.send(Message::text(sub.to_string())).unwrap();
                            subscribed.insert(id, topic);
                        }
                    }
                    _ => {}
                }
            }
            Message::Binary(b) => {
                let (sub, time, payload) = message_data(&b);
                let topic = subscribed
                    .get(&sub)
                    .expect("a subscription of ours")
                    .clone();
                let pc = PointCloud::decode(payload).expect("a foxglove.PointCloud");
                let frame = pc.to_frame().unwrap();
                assert_eq!(frame.time_ns, time, "log time = the frame's timestamp");
                frames
                    .entry(topic)
                    .or_default()
                    .push((time, frame.positions.len()));
            }
            _ => {}
        }
    }
    eprintln!("received over {url}: {frames:?}");
    assert!(server_info, "serverInfo first");
    assert!(enough(&frames), "too few frames: {frames:?}");
    for (time, n) in &frames["/fluid"] {
        assert_eq!(
            *n, fluid_n,
            "/fluid at {time} ns: the scene's fluid particles"
        );
    }
    assert_eq!(frames["/boundary"][0], (0, boundary_n));
    let times: Vec<u64> = frames["/fluid"].iter().map(|f| f.0).collect();
    assert!(
        times.windows(2).any(|w| w[1] > w[0]),
        "frames of the run as it goes on: {times:?}"
    );
    drop(ws);
    let status = child.wait().unwrap();
    let rest: Vec<String> = stderr.try_iter().collect();
    assert!(
        status.success(),
        "lf rollout --live failed:\n{}",
        rest.join("\n")
    );

    // The same rollout without --live, and with --live but no client: the same bytes.
    let plain_out = dir.0.join("plain.mcap");
    run_to_end(rollout(&plain_out, None));
    let idle_out = dir.0.join("idle.mcap");
    let idle = run_to_end(rollout(&idle_out, Some("127.0.0.1:0")));
    assert!(
        idle.contains("live: streaming to ws://127.0.0.1:"),
        "{idle}"
    );
    let plain = std::fs::read(&plain_out).unwrap();
    assert!(
        std::fs::read(&live_out).unwrap() == plain,
        "--live with a client changed the file"
    );
    assert!(
        std::fs::read(&idle_out).unwrap() == plain,
        "--live without a client changed the file"
    );
}

#[test]
fn a_bad_live_address_is_refused_before_the_run() {
    let dir = Scratch::new("bad-addr");
    let out = dir.0.join("r.mcap");
    let run = rollout(&out, Some("localhost")).output().unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("error: --live localhost: expected IP:PORT"),
        "{stderr}"
    );
    assert!(
        !stderr.contains("adapter:"),
        "refused before the GPU opens: {stderr}"
    );
    assert!(!out.exists());
}
