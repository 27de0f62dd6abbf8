//! The server against a WebSocket client on loopback.

use std::borrow::Cow;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use pourit_session::topics::SchemaDef;
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::WebSocketStream;

use super::*;

type Ws = WebSocketStream<TcpStream>;

fn schema(name: &str) -> SchemaDef {
    SchemaDef { name: name.into(), encoding: "protobuf".into(), data: Cow::Borrowed(&[1, 2, 3]) }
}

fn start(opts: ServerOptions) -> Viewer {
    Viewer::start(ServerOptions { bind: "127.0.0.1:0".parse().unwrap(), ..opts }, &tokio::runtime::Handle::current()).unwrap()
}

async fn connect(v: &Viewer, protocol: Option<&str>) -> Result<Ws, tokio_tungstenite::tungstenite::Error> {
    let tcp = TcpStream::connect(v.local_addr()).await.unwrap();
    let mut req = format!("ws://{}/", v.local_addr()).into_client_request().unwrap();
    if let Some(p) = protocol {
        req.headers_mut().insert("sec-websocket-protocol", HeaderValue::from_str(p).unwrap());
    }
    tokio_tungstenite::client_async(req, tcp).await.map(|(ws, _)| ws)
}

async fn next(ws: &mut Ws) -> Message {
    tokio::time::timeout(Duration::from_secs(5), ws.next()).await.expect("a message within 5 s").expect("open").expect("no error")
}

async fn next_json(ws: &mut Ws) -> serde_json::Value {
    match next(ws).await {
        Message::Text(t) => serde_json::from_str(t.as_str()).unwrap(),
        other => panic!("expected text, got {other:?}"),
    }
}

async fn until(f: impl Fn() -> bool) {
    for _ in 0..500 {
        if f() {
            return;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("condition not reached in 5 s");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_sees_advertised_channels_and_gets_what_it_subscribed() {
    let v = start(ServerOptions { latched_topics: vec!["/cal".into()], ..ServerOptions::default() });
    // Before any client: the latched message is kept, the other is not kept anywhere.
    v.send("/cal", &schema("a.Cal"), 5, b"calibration");
    v.send("/img", &schema("a.Img"), 6, b"lost");
    let mut ws = connect(&v, Some(SUBPROTOCOL)).await.unwrap();
    let info = next_json(&mut ws).await;
    assert_eq!(info["op"], "serverInfo");
    assert_eq!(info["capabilities"], serde_json::json!([]));
    let adv = next_json(&mut ws).await;
    assert_eq!(adv["op"], "advertise");
    let chans = adv["channels"].as_array().unwrap();
    assert_eq!(chans.len(), 2);
    assert_eq!((chans[0]["id"].as_u64(), chans[0]["topic"].as_str(), chans[0]["schema"].as_str()), (Some(1), Some("/cal"), Some("AQID")));
    ws.send(Message::text(r#"{"op":"subscribe","subscriptions":[{"id":10,"channelId":1},{"id":11,"channelId":2},{"id":12,"channelId":99}]}"#)).await.unwrap();
    // The latched calibration arrives at once; the unknown channel is reported.
    let mut got = Vec::new();
    let mut status = None;
    for _ in 0..2 {
        match next(&mut ws).await {
            Message::Binary(b) => got.push(b.to_vec()),
            Message::Text(t) => status = Some(t.to_string()),
            other => panic!("{other:?}"),
        }
    }
    assert!(status.unwrap().contains("unknown channel id 99"));
    assert_eq!(got[0], [&[1u8, 10, 0, 0, 0, 5, 0, 0, 0, 0, 0, 0, 0][..], b"calibration"].concat());
    until(|| v.subscriptions() == 2).await;
    v.send("/img", &schema("a.Img"), 7, b"frame");
    match next(&mut ws).await {
        Message::Binary(b) => assert_eq!(&b[..], [&[1u8, 11, 0, 0, 0, 7, 0, 0, 0, 0, 0, 0, 0][..], b"frame"].concat()),
        other => panic!("{other:?}"),
    }
    // A new channel is advertised when first used, and a subscription on its advertisement gets
    // the message that advertised it.
    v.send("/new", &schema("a.New"), 8, b"first");
    let adv = next_json(&mut ws).await;
    assert_eq!((adv["channels"][0]["id"].as_u64(), adv["channels"][0]["topic"].as_str()), (Some(3), Some("/new")));
    ws.send(Message::text(r#"{"op":"subscribe","subscriptions":[{"id":13,"channelId":3}]}"#)).await.unwrap();
    match next(&mut ws).await {
        Message::Binary(b) => assert_eq!(&b[..], [&[1u8, 13, 0, 0, 0, 8, 0, 0, 0, 0, 0, 0, 0][..], b"first"].concat()),
        other => panic!("{other:?}"),
    }
    until(|| v.subscriptions() == 3).await;
    ws.send(Message::text(r#"{"op":"unsubscribe","subscriptionIds":[11]}"#)).await.unwrap();
    until(|| v.subscriptions() == 2).await;
    let s = v.stats();
    assert_eq!((s.clients_connected, s.channels, s.messages_dropped), (1, 3, 0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_unknown_operations_and_binary_close_the_connection() {
    let v = start(ServerOptions::default());
    for (bad, kind) in [
        (Message::text("}{ not json"), "malformed_message"),
        (Message::text(r#"{"op":"advertise","channels":[]}"#), "unknown_operation"),
        (Message::text(r#"{"op":"setParameters","parameters":[]}"#), "unknown_operation"),
        (Message::binary(vec![1u8, 0, 0, 0, 0]), "binary_message"),
        (Message::text("x".repeat(100_000)), "message_too_large"),
    ] {
        let mut ws = connect(&v, Some(SUBPROTOCOL)).await.unwrap();
        assert_eq!(next_json(&mut ws).await["op"], "serverInfo");
        let _ = ws.send(bad).await;
        // The server's close frame (1008), then the end of the stream.
        let mut closed = None;
        while let Ok(Some(m)) = tokio::time::timeout(Duration::from_secs(5), ws.next()).await {
            match m {
                Ok(Message::Close(f)) => closed = f.map(|f| u16::from(f.code)),
                Ok(_) => {}
                Err(_) => break,
            }
        }
        assert_eq!(closed, Some(1008), "{kind}");
        until(|| v.stats().clients_refused.get(kind).copied() >= Some(1)).await;
    }
    until(|| v.stats().clients_connected == 0).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_handshake_needs_the_protocol_and_room() {
    let v = start(ServerOptions { max_clients: 1, ..ServerOptions::default() });
    assert!(connect(&v, None).await.is_err());
    assert!(connect(&v, Some("other.v1")).await.is_err());
    let _first = connect(&v, Some(&format!("x, {SUBPROTOCOL}"))).await.unwrap();
    until(|| v.stats().clients_connected == 1).await;
    assert!(connect(&v, Some(SUBPROTOCOL)).await.is_err());
    let s = v.stats();
    assert_eq!(s.clients_refused.get("no_subprotocol"), Some(&2));
    assert_eq!(s.clients_refused.get("server_full"), Some(&1));
    // A connection that never completes its handshake is closed.
    let v = start(ServerOptions { handshake_timeout: Duration::from_millis(200), ..ServerOptions::default() });
    let _idle = TcpStream::connect(v.local_addr()).await.unwrap();
    until(|| v.stats().clients_refused.get("handshake_timeout") == Some(&1)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_stops_reading_costs_bounded_memory_and_drops_counted() {
    let bound = 1 << 20;
    let v = start(ServerOptions { client_queue_bytes: bound, ..ServerOptions::default() });
    let mut ws = connect(&v, Some(SUBPROTOCOL)).await.unwrap();
    v.send("/img", &schema("a.Img"), 0, b"x");
    assert_eq!(next_json(&mut ws).await["op"], "serverInfo");
    assert_eq!(next_json(&mut ws).await["op"], "advertise");
    ws.send(Message::text(r#"{"op":"subscribe","subscriptions":[{"id":1,"channelId":1}]}"#)).await.unwrap();
    until(|| v.subscriptions() == 1).await;
    // The client reads nothing more: 400 MB offered in 100 kB messages.
    let payload = vec![7u8; 100_000];
    for k in 0..4000u64 {
        v.send("/img", &schema("a.Img"), k, &payload);
        assert!(v.queued_bytes() <= bound + payload.len() + 13, "{}", v.queued_bytes());
    }
    let s = v.stats();
    assert!(s.messages_dropped > 3000, "{s:?}");
    assert_eq!(s.clients_connected, 1);
}
