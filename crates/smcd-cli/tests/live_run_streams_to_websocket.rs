//! `smcd run --tiny --live --live-port 0` serves its log on a Foxglove WebSocket server on
//! 127.0.0.1: a client speaking the Foxglove protocol connects while the run trains,
//! receives the server info and the advertisement of the log's channels with their
//! schemas, subscribes to `/tf` and receives transforms that decode to the arms' frames
//! (the server binds the loopback address only); the run still writes its files.
//! `smcd ant eval --live` streams its episode the same way: the robot's frame on `/tf`
//! and its scene, command and reward channels.

use std::io::{BufRead, BufReader};
use std::net::{IpAddr, TcpStream, UdpSocket};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use foxglove::messages::FrameTransform;
use prost::Message as _;
use serde_json::{Value, json};
use tungstenite::client::IntoClientRequest;
use tungstenite::http::HeaderValue;

/// A non-loopback IPv4 address of this machine, if it has one (no packet is sent).
fn outward_address() -> Option<IpAddr> {
    let s = UdpSocket::bind("0.0.0.0:0").ok()?;
    s.connect("192.0.2.1:9").ok()?;
    let ip = s.local_addr().ok()?.ip();
    (!ip.is_loopback() && !ip.is_unspecified()).then_some(ip)
}

/// A running `smcd` with a live server, and a WebSocket client connected to it.
struct Live {
    child: std::process::Child,
    stderr: BufReader<std::process::ChildStderr>,
    ws: tungstenite::WebSocket<TcpStream>,
}

/// Start `smcd args` (which must ask for `--live --live-port 0`), read the server's URL from
/// its stderr, check that only the loopback interface answers, and connect.
fn start_live(args: &[&std::ffi::OsStr]) -> Live {
    let mut child = Command::new(env!("CARGO_BIN_EXE_smcd"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("smcd runs");
    // The URL is the first thing on stderr (also with --quiet).
    let mut stderr = BufReader::new(child.stderr.take().unwrap());
    let mut line = String::new();
    stderr.read_line(&mut line).unwrap();
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("ws://"))
        .unwrap_or_else(|| panic!("no ws:// URL in {line:?}"))
        .to_string();
    let addr = url.trim_start_matches("ws://").to_string();
    assert!(addr.starts_with("127.0.0.1:"), "{url}");
    let port: u16 = addr.rsplit(':').next().unwrap().parse().unwrap();
    assert_ne!(port, 0);
    // Only the loopback interface answers.
    if let Some(ip) = outward_address() {
        let outside = TcpStream::connect_timeout(&(ip, port).into(), Duration::from_secs(2));
        assert!(outside.is_err(), "the live server answered on {ip}:{port}");
    }

    let stream = TcpStream::connect(&addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(60)))
        .unwrap();
    let mut request = url.as_str().into_client_request().unwrap();
    request.headers_mut().insert(
        "sec-websocket-protocol",
        HeaderValue::from_static("foxglove.sdk.v1"),
    );
    let (ws, response) = tungstenite::client(request, stream).expect("handshake");
    assert_eq!(
        response.headers()["sec-websocket-protocol"],
        "foxglove.sdk.v1"
    );
    Live { child, stderr, ws }
}

/// What a client saw: the server info, the advertised channels, the transforms of `/tf`.
struct Seen {
    server_info: Option<Value>,
    channels: Vec<Value>,
    transforms: Vec<FrameTransform>,
}

/// Subscribe to `/tf` once it is advertised and read until `n` transforms have come.
fn read_transforms(ws: &mut tungstenite::WebSocket<TcpStream>, n: usize) -> Seen {
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut server_info = None;
    let mut channels: Vec<Value> = Vec::new();
    let mut subscribed_tf = None;
    let mut transforms: Vec<FrameTransform> = Vec::new();
    let mut retries = 0;
    while transforms.len() < n {
        assert!(
            Instant::now() < deadline,
            "no transforms within the deadline"
        );
        match ws.read().expect("a message from the server") {
            tungstenite::Message::Text(text) => {
                let v: Value = serde_json::from_str(&text).unwrap();
                match v["op"].as_str().unwrap() {
                    "serverInfo" => server_info = Some(v),
                    "advertise" => channels.extend(v["channels"].as_array().unwrap().clone()),
                    // The SDK (0.30.3) sends a new channel's advertisement before it adds
                    // the channel to the client's table, so a client that subscribes at once
                    // can be told the channel is unknown; a client then subscribes again.
                    "status" => {
                        let msg = v["message"].as_str().unwrap();
                        match subscribed_tf {
                            Some(id) if msg == format!("Unknown channel ID: {id}") => {
                                retries += 1;
                                assert!(retries <= 100, "subscribing to /tf keeps failing");
                                subscribed_tf = None;
                            }
                            _ => panic!("unexpected status {v}"),
                        }
                    }
                    _ => {}
                }
            }
            tungstenite::Message::Binary(data) => {
                // Message data: opcode 1, subscription id (u32), log time (u64), payload.
                assert_eq!(data[0], 1, "message data opcode");
                let sub = u32::from_le_bytes(data[1..5].try_into().unwrap());
                assert_eq!(sub, 1, "our only subscription");
                let log_time = u64::from_le_bytes(data[5..13].try_into().unwrap());
                let tf = FrameTransform::decode(&data[13..]).unwrap();
                assert_eq!(tf.timestamp.unwrap().total_nanos(), log_time);
                transforms.push(tf);
            }
            _ => {}
        }
        if subscribed_tf.is_none()
            && let Some(tf) = channels.iter().find(|c| c["topic"] == "/tf")
        {
            let id = tf["id"].as_u64().unwrap();
            ws.send(tungstenite::Message::Text(
                json!({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": id}]})
                    .to_string()
                    .into(),
            ))
            .unwrap();
            subscribed_tf = Some(id);
        }
    }
    Seen {
        server_info,
        channels,
        transforms,
    }
}

#[test]
fn live_run_streams_to_websocket() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let args = [
        "run",
        "--tiny",
        "--live",
        "--live-port",
        "0",
        "--quiet",
        "--out",
    ];
    let mut args: Vec<&std::ffi::OsStr> = args.iter().map(std::ffi::OsStr::new).collect();
    args.push(out.as_os_str());
    let Live {
        mut child,
        mut stderr,
        mut ws,
    } = start_live(&args);
    let Seen {
        server_info,
        channels,
        transforms,
    } = read_transforms(&mut ws, 16);
    let info = server_info.expect("serverInfo first");
    assert!(info["name"].as_str().unwrap().starts_with("smcd"));
    let by_topic = |t: &str| {
        channels
            .iter()
            .find(|c| c["topic"] == t)
            .unwrap_or_else(|| panic!("{t} not advertised"))
            .clone()
    };
    let scene = by_topic("/control/m_smcd/scene");
    assert_eq!(scene["schemaName"], "foxglove.SceneUpdate");
    assert_eq!(scene["encoding"], "protobuf");
    let filter = by_topic("/control/m_smcd/filter");
    assert_eq!(filter["schemaName"], "smcd.FilterState");
    assert_eq!(filter["encoding"], "json");
    let schema: Value = serde_json::from_str(filter["schema"].as_str().unwrap()).unwrap();
    assert_eq!(schema["title"], "smcd.FilterState");
    assert_eq!(
        by_topic("/lookahead/cells")["schemaName"],
        "smcd.LookaheadCell"
    );
    // The transforms place the eight arms side by side (4 per row, 5.5 m apart), in time
    // order at multiples of dt (the subscription may start after step 0).
    let times: Vec<u64> = transforms
        .iter()
        .map(|t| t.timestamp.unwrap().total_nanos())
        .collect();
    assert!(times.windows(2).all(|w| w[0] <= w[1]), "{times:?}");
    assert!(times.iter().all(|t| t % 50_000_000 == 0), "{times:?}");
    for (i, slug) in [
        "oracle",
        "oracle_pf",
        "m_none",
        "m_gd",
        "m_smcd",
        "r_none",
        "r_gd",
        "r_smcd",
    ]
    .iter()
    .enumerate()
    {
        let frame = format!("arm/{slug}");
        let tf = transforms
            .iter()
            .find(|t| t.child_frame_id == frame)
            .unwrap_or_else(|| panic!("no transform of {frame}"));
        assert_eq!(tf.parent_frame_id, "world");
        let p = tf.translation.unwrap();
        let want = [(i % 4) as f64 * 5.5, -((i / 4) as f64) * 5.5, 0.0];
        assert_eq!([p.x, p.y, p.z], want, "{frame}");
    }

    drop(ws);
    let status = child.wait().unwrap();
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut rest).unwrap();
    assert!(status.success(), "smcd run --live failed: {rest}");
    assert!(out.join("run.mcap").exists());
    assert!(out.join("control.json").exists());
}

/// `smcd ant eval --live` (random actions, leg 2 crippled, no file): the episode's frame
/// on `/tf` at multiples of the control step, its channels advertised with their schemas.
#[test]
fn live_ant_eval_streams_to_websocket() {
    let args = [
        "ant",
        "eval",
        "--planner",
        "random",
        "--episodes",
        "1",
        "--steps",
        "60",
        "--cripple",
        "2",
        "--live",
        "--live-port",
        "0",
        "--quiet",
    ];
    let args: Vec<&std::ffi::OsStr> = args.iter().map(std::ffi::OsStr::new).collect();
    let Live {
        mut child,
        mut stderr,
        mut ws,
    } = start_live(&args);
    // Steps go out at the pace of simulated time (3 s for 60 steps): a client connecting at
    // once sees most of them.
    let seen = read_transforms(&mut ws, 10);
    for tf in &seen.transforms {
        assert_eq!(tf.parent_frame_id, "world");
        assert_eq!(tf.child_frame_id, "ant/episode_0");
        assert_eq!(tf.timestamp.unwrap().total_nanos() % 50_000_000, 0);
    }
    for (topic, schema, encoding) in [
        ("/ant/episode_0/scene", "foxglove.SceneUpdate", "protobuf"),
        ("/ant/episode_0/command", "smcd.Command", "json"),
        ("/ant/episode_0/reward", "smcd.Reward", "json"),
    ] {
        let ch = seen
            .channels
            .iter()
            .find(|c| c["topic"] == topic)
            .unwrap_or_else(|| panic!("{topic} not advertised"));
        assert_eq!(ch["schemaName"], schema, "{topic}");
        assert_eq!(ch["encoding"], encoding, "{topic}");
    }
    drop(ws);
    let status = child.wait().unwrap();
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut rest).unwrap();
    assert!(status.success(), "smcd ant eval --live failed: {rest}");
}
