//! The messages of the Foxglove WebSocket protocol this server sends and accepts.

use std::collections::BTreeMap;

use base64::Engine as _;
use serde::Deserialize;
use serde_json::json;

/// Opcode of a binary message-data frame.
pub const MESSAGE_DATA: u8 = 0x01;
/// Header of a message-data frame: opcode, subscription id, log time.
pub const DATA_HEADER: usize = 1 + 4 + 8;

/// A channel as advertised.
#[derive(Debug, Clone)]
pub struct Channel {
    pub id: u32,
    pub topic: String,
    /// `protobuf` or `json`.
    pub encoding: &'static str,
    pub schema_name: String,
    /// `protobuf` (base64 FileDescriptorSet on the wire) or `jsonschema` (the schema as text).
    pub schema_encoding: String,
    pub schema: Vec<u8>,
}

impl Channel {
    fn json(&self) -> serde_json::Value {
        let schema = if self.schema_encoding == "protobuf" { base64::engine::general_purpose::STANDARD.encode(&self.schema) } else { String::from_utf8_lossy(&self.schema).into_owned() };
        json!({ "id": self.id, "topic": self.topic, "encoding": self.encoding, "schemaName": self.schema_name, "schema": schema, "schemaEncoding": self.schema_encoding })
    }
}

pub fn server_info(name: &str, metadata: &BTreeMap<String, String>, session_id: &str) -> String {
    json!({ "op": "serverInfo", "name": name, "capabilities": [], "supportedEncodings": [], "metadata": metadata, "sessionId": session_id }).to_string()
}

pub fn advertise<'a>(channels: impl IntoIterator<Item = &'a Channel>) -> String {
    let list: Vec<_> = channels.into_iter().map(Channel::json).collect();
    json!({ "op": "advertise", "channels": list }).to_string()
}

/// Status levels of the protocol.
#[derive(Debug, Clone, Copy)]
pub enum Level {
    Warning = 1,
    Error = 2,
}

pub fn status(level: Level, message: &str) -> String {
    json!({ "op": "status", "level": level as u8, "message": message }).to_string()
}

/// A message-data frame for one subscription.
pub fn message_data(subscription: u32, log_time_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut v = Vec::with_capacity(DATA_HEADER + payload.len());
    v.push(MESSAGE_DATA);
    v.extend_from_slice(&subscription.to_le_bytes());
    v.extend_from_slice(&log_time_ns.to_le_bytes());
    v.extend_from_slice(payload);
    v
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
pub struct Subscription {
    pub id: u32,
    pub channel_id: u32,
}

/// What a client may ask.
#[derive(Debug)]
pub enum Request {
    Subscribe(Vec<Subscription>),
    Unsubscribe(Vec<u32>),
}

/// Why a client's message was refused (the reason its connection is closed).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Refusal {
    /// Not JSON, or JSON without a string `op`.
    Malformed(String),
    /// An operation this server does not offer (it advertises no capabilities).
    UnknownOp(String),
}

impl Refusal {
    /// The counter name in the stats.
    pub fn kind(&self) -> &'static str {
        match self {
            Refusal::Malformed(_) => "malformed_message",
            Refusal::UnknownOp(_) => "unknown_operation",
        }
    }
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refusal::Malformed(why) => write!(f, "malformed message: {why}"),
            Refusal::UnknownOp(op) => write!(f, "unknown operation {op:?} (this server accepts subscribe and unsubscribe)"),
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SubscribeMsg {
    #[allow(dead_code)]
    op: String,
    subscriptions: Vec<Subscription>,
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase", deny_unknown_fields)]
struct UnsubscribeMsg {
    #[allow(dead_code)]
    op: String,
    subscription_ids: Vec<u32>,
}

/// Parses a client's text message.
pub fn parse(text: &str) -> Result<Request, Refusal> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| Refusal::Malformed(e.to_string()))?;
    let op = v.get("op").and_then(|o| o.as_str()).ok_or_else(|| Refusal::Malformed("no string field \"op\"".into()))?.to_string();
    match op.as_str() {
        "subscribe" => serde_json::from_value::<SubscribeMsg>(v).map(|m| Request::Subscribe(m.subscriptions)).map_err(|e| Refusal::Malformed(format!("subscribe: {e}"))),
        "unsubscribe" => serde_json::from_value::<UnsubscribeMsg>(v).map(|m| Request::Unsubscribe(m.subscription_ids)).map_err(|e| Refusal::Malformed(format!("unsubscribe: {e}"))),
        _ => Err(Refusal::UnknownOp(op.chars().take(64).collect())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn message_data_is_laid_out_as_the_protocol_says() {
        let f = message_data(0x0403_0201, 0x0c0b_0a09_0807_0605, b"xy");
        assert_eq!(f, [1, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, b'x', b'y']);
    }

    #[test]
    fn subscribe_and_unsubscribe_parse_and_the_rest_is_refused() {
        match parse(r#"{"op":"subscribe","subscriptions":[{"id":7,"channelId":2}]}"#) {
            Ok(Request::Subscribe(s)) => assert_eq!((s[0].id, s[0].channel_id), (7, 2)),
            other => panic!("{other:?}"),
        }
        assert!(matches!(parse(r#"{"op":"unsubscribe","subscriptionIds":[7]}"#), Ok(Request::Unsubscribe(ids)) if ids == [7]));
        assert_eq!(parse(r#"{"op":"advertise","channels":[]}"#).unwrap_err().kind(), "unknown_operation");
        assert_eq!(parse(r#"{"op":"getParameters","parameterNames":[]}"#).unwrap_err().kind(), "unknown_operation");
        for bad in ["not json", "{}", r#"{"op":1}"#, r#"{"op":"subscribe"}"#, r#"{"op":"subscribe","subscriptions":[{"id":-1,"channelId":2}]}"#, r#"{"op":"subscribe","subscriptions":[{"id":1,"channelId":2,"x":0}]}"#] {
            assert_eq!(parse(bad).unwrap_err().kind(), "malformed_message", "{bad}");
        }
    }

    #[test]
    fn protobuf_schemas_are_base64_json_schemas_text() {
        let c = Channel { id: 3, topic: "/t".into(), encoding: "protobuf", schema_name: "a.B".into(), schema_encoding: "protobuf".into(), schema: vec![0, 255] };
        let v: serde_json::Value = serde_json::from_str(&advertise([&c])).unwrap();
        assert_eq!(v["channels"][0]["schema"], "AP8=");
        assert_eq!(v["channels"][0]["schemaName"], "a.B");
        let j = Channel { encoding: "json", schema_encoding: "jsonschema".into(), schema: br#"{"type":"object"}"#.to_vec(), ..c };
        let v: serde_json::Value = serde_json::from_str(&advertise([&j])).unwrap();
        assert_eq!(v["channels"][0]["schema"], r#"{"type":"object"}"#);
        assert_eq!(v["channels"][0]["encoding"], "json");
    }
}
