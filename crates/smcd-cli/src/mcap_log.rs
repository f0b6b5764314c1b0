//! MCAP logs through the Foxglove SDK (`foxglove` crate): one log is a
//! [`foxglove::Context`] whose channels go to an MCAP file and, with `--live`, to a
//! Foxglove WebSocket server on 127.0.0.1 ([`LiveServer`]), so the same channels can be
//! watched while a command runs.
//!
//! - Foxglove's well-known schemas (`foxglove.SceneUpdate`, `foxglove.FrameTransform`) are
//!   the SDK's typed messages, written as protobuf (schema encoding `protobuf`, a
//!   `FileDescriptorSet`).
//! - smcd's own messages are serde + schemars types ([`JsonMessage`]), written as JSON with
//!   a JSON Schema (draft 7, definitions inlined: Foxglove's reader takes no `$ref`) named
//!   `smcd.<Type>`.
//! - Log times are nanoseconds of simulated time (`k · dt`); chunks are zstd-compressed; a
//!   metadata record `smcd` holds the version, the command line, the seed and the whole
//!   configuration as JSON (and the control task's `dt_s` and target speed if it has one).
//! - With a live server, steps are sent no faster than simulated time ([`McapLog::advance_to`]),
//!   so a log written after a fast experiment still plays at its own pace.
//!
//! The topics: [`arm_log`](crate::arm_log) (two-link arm: look-ahead cells and control),
//! [`scene_log`](crate::scene_log) (3D episodes of rigid bodies: the quadruped, the drone).

use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, anyhow, bail};
use foxglove::{
    Channel, Context, Encode, McapCompression, McapWriteOptions, McapWriterHandle, Schema,
};
use schemars::JsonSchema;
use schemars::generate::SchemaSettings;
use serde::Serialize;
use serde_json::json;

use crate::cli::LiveArgs;
use crate::results::{ConfigRecord, command_line, version};

/// Name of the metadata record.
pub const METADATA_NAME: &str = "smcd";

/// The only address the live server binds.
#[cfg(feature = "live")]
pub const LIVE_HOST: &str = "127.0.0.1";

/// Nanoseconds of `seconds` (simulated time; negative and NaN give 0).
pub fn nanos(seconds: f64) -> u64 {
    (seconds * 1e9).round().max(0.0) as u64
}

/// A Foxglove timestamp of a nanosecond log time.
pub fn timestamp(ns: u64) -> foxglove::messages::Timestamp {
    // Simulated times stay far below u32::MAX seconds (136 years).
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    foxglove::messages::Timestamp::new(sec, (ns % 1_000_000_000) as u32)
}

/// A JSON number, or 0 for a non-finite value (JSON has no NaN; the schemas say number).
pub fn finite(v: f64) -> f64 {
    if v.is_finite() { v } else { 0.0 }
}

/// A topic-safe slug of a label: `M+SMCD` → `m_smcd`, `Oracle+PF` → `oracle_pf`.
pub fn slug(label: &str) -> String {
    label
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .collect()
}

/// One of smcd's own messages: a serde + schemars type logged as JSON with its JSON
/// Schema under [`JsonMessage::SCHEMA_NAME`]. Fields must be plain (numbers, strings,
/// booleans, arrays, nested structs): no `Option` (a nullable type) and no NaN (written as
/// `null`; use [`finite`]).
pub trait JsonMessage: Serialize + JsonSchema {
    /// The schema's name in the log, `smcd.<Type>`.
    const SCHEMA_NAME: &'static str;
}

/// A [`JsonMessage`] as the SDK logs it (`Channel<Json<T>>`).
#[derive(Debug, Clone, PartialEq)]
pub struct Json<T>(pub T);

/// The JSON Schema of `T` as the log stores it: draft 7, subschemas inlined, titled with its
/// schema name.
pub fn json_schema<T: JsonMessage>() -> serde_json::Value {
    let settings = SchemaSettings::draft07().with(|s| s.inline_subschemas = true);
    let schema = settings.into_generator().into_root_schema_for::<T>();
    let mut value = serde_json::to_value(schema).unwrap_or_else(|_| json!({}));
    value["title"] = json!(T::SCHEMA_NAME);
    value
}

impl<T: JsonMessage> Encode for Json<T> {
    type Error = serde_json::Error;

    fn get_schema() -> Option<Schema> {
        Some(Schema::new(
            T::SCHEMA_NAME,
            "jsonschema",
            json_schema::<T>().to_string().into_bytes(),
        ))
    }

    fn get_message_encoding() -> String {
        "json".to_string()
    }

    fn encode(&self, buf: &mut impl foxglove::bytes::BufMut) -> Result<(), Self::Error> {
        serde_json::to_writer(foxglove::bytes::BufMut::writer(buf), &self.0)
    }
}

/// A Foxglove WebSocket server on [`LIVE_HOST`] that a command's logs also send their
/// channels to (`--live`). Clones share the server.
#[cfg(feature = "live")]
#[derive(Debug, Clone)]
pub struct LiveServer {
    inner: Arc<LiveInner>,
}

#[cfg(feature = "live")]
#[derive(Debug)]
struct LiveInner {
    ctx: Arc<Context>,
    handle: Mutex<Option<foxglove::WebSocketServerHandle>>,
    port: u16,
    /// Foxglove's app URL that opens this server.
    app_url: String,
}

#[cfg(feature = "live")]
impl LiveServer {
    /// Start the server if `args` ask for it, and print its URL to stderr (also with
    /// `--quiet`: it is what `--live` is for). Start it before the work, so a viewer can
    /// connect while the command computes.
    pub fn start(args: &LiveArgs) -> Result<Option<Self>> {
        if !args.live {
            return Ok(None);
        }
        let ctx = Context::new();
        let handle = ctx
            .websocket_server()
            .name(format!("smcd {}", version()))
            .bind(LIVE_HOST, args.live_port)
            .start_blocking()
            .with_context(|| {
                format!("starting the live server on {LIVE_HOST}:{}", args.live_port)
            })?;
        let live = LiveServer {
            inner: Arc::new(LiveInner {
                ctx,
                port: handle.port(),
                app_url: handle.app_url().to_string(),
                handle: Mutex::new(Some(handle)),
            }),
        };
        eprintln!(
            "live: Foxglove WebSocket server at {} (in Foxglove: Open connection → Foxglove WebSocket, or {})",
            live.url(),
            live.inner.app_url
        );
        Ok(Some(live))
    }

    /// The WebSocket URL, `ws://127.0.0.1:<port>`.
    pub fn url(&self) -> String {
        format!("ws://{LIVE_HOST}:{}", self.inner.port)
    }

    /// The context whose channels the server sends.
    fn context(&self) -> Arc<Context> {
        self.inner.ctx.clone()
    }

    /// Stop the server and wait until it has (later calls do nothing).
    pub fn stop(&self) {
        let handle = self
            .inner
            .handle
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take();
        if let Some(h) = handle {
            h.stop().wait_blocking();
        }
    }
}

/// The live server of a build without the `live` feature: there is none (the type has no
/// values), and asking for one is an error that says how to build it.
#[cfg(not(feature = "live"))]
#[derive(Debug, Clone)]
pub enum LiveServer {}

#[cfg(not(feature = "live"))]
impl LiveServer {
    /// `None`, or an error if `args` ask for the server.
    pub fn start(args: &LiveArgs) -> Result<Option<Self>> {
        if args.live {
            bail!(
                "--live needs smcd built with the `live` feature (cargo build --release -p smcd-cli --features live)"
            );
        }
        Ok(None)
    }

    fn context(&self) -> Arc<Context> {
        match *self {}
    }

    /// Nothing to stop.
    pub fn stop(&self) {
        match *self {}
    }
}

/// The first I/O error of a writer, kept for [`McapLog::finish`]: the SDK's sinks report a
/// failed write only as a log warning.
#[derive(Debug, Default, Clone)]
struct IoLatch(Arc<Mutex<Option<String>>>);

impl IoLatch {
    fn record<T>(&self, r: io::Result<T>) -> io::Result<T> {
        if let Err(e) = &r {
            self.0
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .get_or_insert_with(|| e.to_string());
        }
        r
    }

    fn first(&self) -> Option<String> {
        self.0
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }
}

/// A file writer that latches its first error.
#[derive(Debug)]
struct LatchedFile {
    file: BufWriter<File>,
    latch: IoLatch,
}

impl Write for LatchedFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let r = self.file.write(buf);
        self.latch.record(r)
    }
    fn flush(&mut self) -> io::Result<()> {
        let r = self.file.flush();
        self.latch.record(r)
    }
}

impl Seek for LatchedFile {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        let r = self.file.seek(pos);
        self.latch.record(r)
    }
}

/// The MCAP file of a log.
#[derive(Debug)]
struct FileSink {
    handle: McapWriterHandle<LatchedFile>,
    latch: IoLatch,
    path: PathBuf,
}

/// A log being written: an MCAP file, a live server, or both. Channels are made with
/// [`McapLog::channel`]; messages go to every sink of the log. Writing from several
/// threads is safe (each channel keeps its own sequence numbers).
#[derive(Debug)]
pub struct McapLog {
    ctx: Arc<Context>,
    file: Option<FileSink>,
    live: Option<LiveServer>,
    /// Wall-clock origin of the live pace: (when, the log time it stood for).
    pace: Mutex<Option<(Instant, u64)>>,
}

impl McapLog {
    /// A log to `path` (created or truncated) and/or to `live`; the metadata record holds
    /// the configuration, seed and version (and the control task's time step and target
    /// speed if it has one).
    pub fn create(
        path: Option<&Path>,
        config: &impl ConfigRecord,
        live: Option<&LiveServer>,
    ) -> Result<Self> {
        if path.is_none() && live.is_none() {
            bail!("a log needs a file or a live server");
        }
        let ctx = live.map_or_else(Context::new, LiveServer::context);
        let file = match path {
            Some(path) => Some(Self::open(&ctx, path, config)?),
            None => None,
        };
        Ok(McapLog {
            ctx,
            file,
            live: live.cloned(),
            pace: Mutex::new(None),
        })
    }

    fn open(ctx: &Arc<Context>, path: &Path, config: &impl ConfigRecord) -> Result<FileSink> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let latch = IoLatch::default();
        let options = McapWriteOptions::new()
            .compression(Some(McapCompression::Zstd))
            .profile("");
        let handle = ctx
            .mcap_writer_with_options(options)
            .create(LatchedFile {
                file: BufWriter::new(file),
                latch: latch.clone(),
            })
            .with_context(|| format!("starting MCAP {}", path.display()))?;
        // Numbers are written as JSON writes them.
        let mut metadata = std::collections::BTreeMap::new();
        metadata.insert("version".to_string(), version().to_string());
        metadata.insert("command".to_string(), command_line());
        metadata.insert(
            "config".to_string(),
            serde_json::to_value(config)?.to_string(),
        );
        metadata.insert("seed".to_string(), json!(config.seed()).to_string());
        if let Some((dt_s, speed)) = config.control_task() {
            metadata.insert("dt_s".to_string(), json!(dt_s).to_string());
            metadata.insert("target_speed_rad_s".to_string(), json!(speed).to_string());
        }
        handle
            .write_metadata(METADATA_NAME, metadata)
            .with_context(|| format!("writing the metadata of {}", path.display()))?;
        Ok(FileSink {
            handle,
            latch,
            path: path.to_path_buf(),
        })
    }

    /// The channel of `topic` for messages of type `T` (the same channel for the same topic
    /// and type), with the method label in its metadata if given.
    pub fn channel<T: Encode>(&self, topic: &str, method: Option<&str>) -> Channel<T> {
        let mut builder = self.ctx.channel_builder(topic);
        if let Some(m) = method {
            builder = builder.add_metadata("method", m);
        }
        builder.build::<T>()
    }

    /// Called before the messages of log time `log_time_ns`: with a live server, waits
    /// until that much wall time has passed since the first call (minus the first call's
    /// log time), so a viewer sees the steps at the pace of simulated time. Without one it
    /// returns at once.
    pub fn advance_to(&self, log_time_ns: u64) {
        if self.live.is_none() {
            return;
        }
        let wait = {
            let mut pace = self.pace.lock().unwrap_or_else(PoisonError::into_inner);
            let (origin, origin_ns) = *pace.get_or_insert((Instant::now(), log_time_ns));
            let due = origin + Duration::from_nanos(log_time_ns.saturating_sub(origin_ns));
            due.saturating_duration_since(Instant::now())
        };
        if !wait.is_zero() {
            std::thread::sleep(wait);
        }
    }

    /// Write the summary section and close the file (the live server keeps running for
    /// the rest of the command).
    pub fn finish(self) -> Result<()> {
        let Some(FileSink {
            handle,
            latch,
            path,
        }) = self.file
        else {
            return Ok(());
        };
        let failed = |e: String| anyhow!("writing MCAP {}: {e}", path.display());
        let writer = handle.close().map_err(|e| match latch.first() {
            Some(io) => failed(io),
            None => failed(e.to_string()),
        })?;
        writer
            .file
            .into_inner()
            .map_err(|e| failed(e.to_string()))?;
        if let Some(io) = latch.first() {
            return Err(failed(io));
        }
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use std::collections::BTreeMap;

    use serde_json::Value;

    use super::*;

    /// Foxglove's JSON Schema reader for JSON channels: an object with `properties`; every
    /// field has a single `type` (no `$ref`, no `null`); arrays say their item type;
    /// nested objects recurse.
    pub(crate) fn check_foxglove_readable(schema: &Value, path: &str) {
        assert_eq!(schema["type"], "object", "{path}: not an object");
        let props = schema["properties"]
            .as_object()
            .unwrap_or_else(|| panic!("{path}: no properties"));
        for (name, field) in props {
            let p = format!("{path}.{name}");
            assert!(field.get("$ref").is_none(), "{p}: $ref");
            match field["type"].as_str() {
                Some("boolean" | "string" | "number" | "integer") => {}
                Some("object") => check_foxglove_readable(field, &p),
                Some("array") => match field["items"]["type"].as_str() {
                    Some("boolean" | "string" | "number" | "integer") => {}
                    Some("object") => check_foxglove_readable(&field["items"], &p),
                    other => panic!("{p}: array items of type {other:?}"),
                },
                other => panic!("{p}: type {other:?}"),
            }
        }
    }

    /// A configuration record for tests.
    #[derive(Debug, Serialize)]
    pub(crate) struct TestConfig {
        pub seed: u64,
    }

    impl ConfigRecord for TestConfig {
        fn seed(&self) -> u64 {
            self.seed
        }
        fn control_task(&self) -> Option<(f64, f64)> {
            None
        }
    }

    /// The messages of an MCAP file by topic: (log time, payload), and each channel's
    /// (schema name, schema encoding, message encoding).
    pub(crate) type Topics = BTreeMap<String, Vec<(u64, Vec<u8>)>>;

    /// Read every message of `bytes`.
    pub(crate) fn read_topics(bytes: &[u8]) -> (Topics, BTreeMap<String, [String; 3]>) {
        let mut topics = Topics::new();
        let mut kinds = BTreeMap::new();
        for msg in mcap::MessageStream::new(bytes).unwrap() {
            let msg = msg.unwrap();
            let schema = msg.channel.schema.as_ref().expect("a schema");
            kinds.insert(
                msg.channel.topic.clone(),
                [
                    schema.name.clone(),
                    schema.encoding.clone(),
                    msg.channel.message_encoding.clone(),
                ],
            );
            topics
                .entry(msg.channel.topic.clone())
                .or_default()
                .push((msg.log_time, msg.data.to_vec()));
        }
        (topics, kinds)
    }

    /// A test message.
    #[derive(Debug, Serialize, JsonSchema)]
    struct Probe {
        /// A value.
        value_m: f64,
        /// Some values.
        values: [f64; 2],
        /// A label.
        label: String,
    }

    impl JsonMessage for Probe {
        const SCHEMA_NAME: &'static str = "smcd.Probe";
    }

    #[test]
    fn slugs_are_topic_safe() {
        assert_eq!(slug("M+SMCD"), "m_smcd");
        assert_eq!(slug("Oracle+PF"), "oracle_pf");
        assert_eq!(slug("Oracle"), "oracle");
    }

    #[test]
    fn timestamps_split_seconds() {
        assert_eq!(nanos(0.05 * 3.0), 150_000_000);
        let t = timestamp(1_500_000_001);
        assert_eq!((t.sec(), t.nsec()), (1, 500_000_001));
    }

    /// A custom message goes through the SDK's MCAP sink as JSON under its schema name,
    /// at the log time given; the metadata record carries version, seed and config.
    #[test]
    fn json_messages_and_metadata_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("probe.mcap");
        let log = McapLog::create(Some(&path), &TestConfig { seed: 42 }, None).unwrap();
        let ch = log.channel::<Json<Probe>>("/probe", Some("M+SMCD"));
        for k in 0..3 {
            ch.log_with_time(
                &Json(Probe {
                    value_m: k as f64 * 0.5,
                    values: [1.0, -2.0],
                    label: format!("k{k}"),
                }),
                nanos(k as f64 * 0.05),
            );
        }
        log.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let (topics, kinds) = read_topics(&bytes);
        assert_eq!(
            kinds["/probe"],
            ["smcd.Probe", "jsonschema", "json"].map(String::from)
        );
        let msgs = &topics["/probe"];
        assert_eq!(
            msgs.iter().map(|m| m.0).collect::<Vec<_>>(),
            [0, 50_000_000, 100_000_000]
        );
        let v: Value = serde_json::from_slice(&msgs[2].1).unwrap();
        assert_eq!(
            v,
            json!({"value_m": 1.0, "values": [1.0, -2.0], "label": "k2"})
        );
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let ch = summary.channels.values().next().unwrap();
        assert_eq!(ch.metadata["method"], "M+SMCD");
        let schema: Value = serde_json::from_slice(&ch.schema.as_ref().unwrap().data).unwrap();
        assert_eq!(schema["title"], "smcd.Probe");
        assert_eq!(schema["properties"]["value_m"]["description"], "A value.");
        check_foxglove_readable(&schema, "smcd.Probe");
        assert!(
            summary
                .chunk_indexes
                .iter()
                .all(|c| c.compression == "zstd")
        );
        let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
        assert_eq!(meta.name, METADATA_NAME);
        assert_eq!(meta.metadata["seed"], "42");
        assert_eq!(meta.metadata["version"], version());
        assert_eq!(meta.metadata["config"], r#"{"seed":42}"#);
        assert!(!meta.metadata.contains_key("dt_s"));
    }

    /// A second run into the same path replaces the file (the SDK's own helper refuses
    /// an existing file).
    #[test]
    fn an_existing_file_is_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("again.mcap");
        for _ in 0..2 {
            let log = McapLog::create(Some(&path), &TestConfig { seed: 1 }, None).unwrap();
            log.finish().unwrap();
        }
        let bytes = std::fs::read(&path).unwrap();
        assert!(mcap::Summary::read(&bytes).unwrap().is_some());
    }

    #[test]
    fn a_log_needs_a_sink() {
        let err = McapLog::create(None, &TestConfig { seed: 1 }, None).unwrap_err();
        assert_eq!(err.to_string(), "a log needs a file or a live server");
    }
}
