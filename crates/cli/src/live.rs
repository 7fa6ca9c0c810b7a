//! `--live [ADDR]`: streams a run to the Foxglove app while it goes on.
//!
//! A Foxglove WebSocket server (the Foxglove SDK's; subprotocol `foxglove.sdk.v1`, the
//! messages of `foxglove.websocket.v1` under the name the SDK negotiates: docs/live.md)
//! starts before the first step and gets every frame the run's MCAP writer writes, as the
//! same encoded `foxglove.PointCloud` on the same topic (`/fluid`, `/boundary`), or, for
//! `lf train`, each metrics record as JSON on `/train/metrics`. The files are written as
//! without `--live`, byte for byte: the server only reads what the writer wrote.
//!
//! Nothing waits for a client. With none connected a frame costs a copy of its bytes (the
//! last one per topic is kept for a client that subscribes later, so `/boundary`, written
//! once at time 0, reaches it too); a slow client has at most [`BACKLOG`] messages queued
//! and loses the oldest beyond that.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServer};

use crate::CliResult;

/// The address `--live` alone serves on: Foxglove's default for a WebSocket connection.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";
/// Messages queued per client before the oldest are dropped (a few seconds of frames at
/// the rates runs reach; 16 frames of 60k particles are about 16 MB).
pub const BACKLOG: usize = 16;

#[derive(clap::Args, Debug, Clone, Default)]
pub struct LiveArgs {
    /// Also stream the run to Foxglove while it goes on: a Foxglove WebSocket server on
    /// ADDR (default 127.0.0.1:8765) gets each frame (metrics for `train`) the files get,
    /// on the same topics; the files are unchanged. Open Foxglove → Open connection →
    /// Foxglove WebSocket → ws://ADDR. No client is waited for; a slow one loses frames.
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = DEFAULT_ADDR)]
    pub live: Option<String>,
}

/// The process's server, once started.
static SERVER: OnceLock<Live> = OnceLock::new();

struct Live {
    ctx: Arc<Context>,
    state: Arc<State>,
    /// A point-cloud writer holds the stream (see [`frame_sink`]).
    claimed: AtomicBool,
    /// `foxglove.PointCloud`'s, as the files have it.
    schema: Schema,
    _server: foxglove::WebSocketServerHandle,
}

/// The message encoding of point-cloud channels (protobuf).
const SCHEMA_ENCODING: &str = lf_data::pointcloud::MESSAGE_ENCODING;

fn point_cloud_schema() -> Schema {
    let (name, encoding, data) = lf_data::pointcloud::schema();
    Schema::new(name, encoding, data.into_owned())
}

#[derive(Default)]
struct State {
    channels: Mutex<BTreeMap<String, Arc<RawChannel>>>,
    /// The last message of each topic and its time, replayed to a client that subscribes.
    last: Mutex<BTreeMap<String, (u64, Vec<u8>)>>,
}

/// Replays a topic's last message to the client that just subscribed to it.
struct Replay(Arc<State>);

impl ServerListener for Replay {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        let topic = channel.topic();
        let raw = self
            .0
            .channels
            .lock()
            .expect("no panics")
            .get(topic)
            .cloned();
        let last = self.0.last.lock().expect("no panics").get(topic).cloned();
        if let (Some(raw), Some((time, bytes))) = (raw, last) {
            raw.log_with_meta_to_sink(&bytes, meta(time), client.sink_id());
        }
    }
}

fn meta(time_ns: u64) -> PartialMetadata {
    PartialMetadata {
        log_time: Some(time_ns),
    }
}

/// `host:port` of `--live`: an IP address (v4, or v6 in brackets) and a port; port 0 picks
/// a free one, which the printed address then names.
fn parse(addr: &str) -> CliResult<SocketAddr> {
    addr.parse().map_err(|_| {
        format!("--live {addr}: expected IP:PORT, e.g. {DEFAULT_ADDR} or [::1]:8765").into()
    })
}

/// Topics a run streams, advertised when the server starts.
pub enum Topic {
    /// `foxglove.PointCloud` frames from a writer's [`frame_sink`].
    PointCloud(&'static str),
    /// JSON records from [`json`].
    Json(&'static str),
}

/// The topics of `rollout` and `generate`.
pub const POINT_CLOUD_TOPICS: [Topic; 2] = [
    Topic::PointCloud(lf_data::BOUNDARY_TOPIC),
    Topic::PointCloud(lf_data::FLUID_TOPIC),
];

/// Starts the server when `--live` was given, before the run's first step, with a channel
/// for each of `topics`, and says how to connect. A second call keeps the first server.
///
/// The channels exist before any client connects because the SDK (0.30.3) advertises a
/// channel made while a client is connected before it can take that client's subscribe:
/// a client that subscribes at once is told "Unknown channel ID". A client that connects
/// later gets every channel advertised before its messages are read. Other topics still
/// work, made on their first message.
pub fn start(args: &LiveArgs, topics: &[Topic]) -> CliResult {
    let Some(addr) = args.live.as_deref() else {
        return Ok(());
    };
    let at = parse(addr)?;
    if SERVER.get().is_some() {
        return Ok(());
    }
    let ctx = Context::new();
    let state = Arc::new(State::default());
    let server = WebSocketServer::new()
        .name(concat!("lfluids ", env!("CARGO_PKG_VERSION")))
        .context(&ctx)
        .bind(at.ip().to_string(), at.port())
        .message_backlog_size(BACKLOG)
        .listener(Arc::new(Replay(state.clone())))
        .start_blocking()
        .map_err(|e| format!("--live {addr}: {e}"))?;
    let url = format!("ws://{}", SocketAddr::new(at.ip(), server.port()));
    eprintln!(
        "live: streaming to {url}: open Foxglove → Open connection → Foxglove WebSocket → {url}"
    );
    let live = Live {
        ctx,
        state,
        claimed: AtomicBool::new(false),
        schema: point_cloud_schema(),
        _server: server,
    };
    for t in topics {
        match t {
            Topic::PointCloud(topic) => live.channel(topic, SCHEMA_ENCODING, Some(&live.schema)),
            Topic::Json(topic) => live.channel(topic, "json", None),
        };
    }
    // Only this thread starts servers, so the cell is still empty.
    let _ = SERVER.set(live);
    Ok(())
}

impl Live {
    /// The channel of `topic`, made (and advertised) on first use.
    fn channel(&self, topic: &str, encoding: &str, schema: Option<&Schema>) -> Arc<RawChannel> {
        let mut channels = self.state.channels.lock().expect("no panics");
        match channels.get(topic) {
            Some(c) => c.clone(),
            None => {
                let c = (self.ctx.channel_builder(topic))
                    .message_encoding(encoding)
                    .schema(schema.cloned())
                    .build_raw()
                    .expect("a message encoding is set");
                channels.insert(topic.to_string(), c.clone());
                c
            }
        }
    }

    fn publish(&self, topic: &str, encoding: &str, schema: Option<&Schema>, time: u64, msg: &[u8]) {
        let raw = self.channel(topic, encoding, schema);
        {
            let mut last = self.state.last.lock().expect("no panics");
            let slot = last.entry(topic.to_string()).or_default();
            slot.0 = time;
            slot.1.clear();
            slot.1.extend_from_slice(msg);
        }
        // No client subscribed: returns at once. Otherwise queued per client, bounded.
        raw.log_with_meta(msg, meta(time));
    }
}

/// Releases the stream when the writer that holds it is done.
struct Claim(&'static Live);

impl Claim {
    /// Through `&self`, so a closure that calls it owns the whole claim (a closure naming
    /// only the field would copy the reference and drop the claim at once).
    fn live(&self) -> &'static Live {
        self.0
    }
}

impl Drop for Claim {
    fn drop(&mut self) {
        self.0.claimed.store(false, Ordering::Release);
    }
}

/// A sink for a point-cloud writer ([`lf_data::RolloutWriter::set_sink`]) streaming its
/// frames, or `None` without `--live` or while another writer holds the stream: `lf
/// generate --jobs N` shows one scene at a time, and a scene that starts while another is
/// shown is not (the next one to start after it ends is).
pub fn frame_sink() -> Option<lf_data::FrameSink> {
    let live = SERVER.get()?;
    live.claimed
        .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
        .ok()?;
    let claim = Claim(live);
    Some(Box::new(move |topic: &str, time: u64, msg: &[u8]| {
        let live = claim.live();
        live.publish(topic, SCHEMA_ENCODING, Some(&live.schema), time, msg)
    }))
}

/// Streams one JSON record (e.g. a metrics line) on `topic` at `time_ns`; nothing
/// without `--live`.
pub fn json(topic: &str, time_ns: u64, text: &str) {
    if let Some(live) = SERVER.get() {
        live.publish(topic, "json", None, time_ns, text.as_bytes());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_writer_holds_the_stream_until_it_is_dropped() {
        let args = LiveArgs {
            live: Some("127.0.0.1:0".into()),
        };
        start(&args, &POINT_CLOUD_TOPICS).unwrap();
        let first = frame_sink().expect("the stream is free");
        assert!(
            frame_sink().is_none(),
            "a second writer while the first holds it"
        );
        drop(first);
        assert!(
            frame_sink().is_some(),
            "free again once the first writer is done"
        );
    }

    #[test]
    fn addresses_are_ip_and_port() {
        assert_eq!(parse("127.0.0.1:8765").unwrap().port(), 8765);
        assert!(parse("[::1]:0").unwrap().is_ipv6());
        let e = parse("localhost").unwrap_err().to_string();
        assert!(
            e.contains("--live localhost") && e.contains("IP:PORT"),
            "{e}"
        );
    }
}
