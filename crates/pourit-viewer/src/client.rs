//! Accepting connections and serving one client: the handshake (protocol named, server not
//! full, within the timeout), a writer draining the client's queue, a reader applying its
//! subscriptions and closing the connection on anything else.

use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;

use futures_util::{SinkExt, StreamExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::watch;
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::{HeaderValue, StatusCode};
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::protocol::{CloseFrame, WebSocketConfig};
use tokio_tungstenite::tungstenite::Message;

use crate::hub::{ClientQueue, Hub, Outgoing};
use crate::protocol::{self, Request as ClientRequest};
use crate::SUBPROTOCOL;

pub async fn accept_loop(listener: TcpListener, hub: Arc<Hub>, mut stop: watch::Receiver<bool>) {
    loop {
        tokio::select! {
            r = listener.accept() => match r {
                Ok((stream, addr)) => {
                    tokio::spawn(serve(stream, addr, hub.clone(), stop.clone()));
                }
                Err(e) => {
                    // Out of file descriptors and the like: wait a little, keep serving.
                    tracing::warn!("viewer: accept failed: {e}");
                    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                }
            },
            _ = stop.changed() => return,
        }
    }
}

fn refuse(status: StatusCode, why: &str) -> ErrorResponse {
    let mut r = ErrorResponse::new(Some(why.to_string()));
    *r.status_mut() = status;
    r
}

/// Checks the handshake: the client must offer the protocol, and the server must have room.
fn handshake_check(req: &Request, mut resp: Response, hub: &Hub) -> Result<Response, ErrorResponse> {
    let offered = req.headers().get_all("sec-websocket-protocol").iter().filter_map(|v| v.to_str().ok()).flat_map(|v| v.split(',')).any(|p| p.trim() == SUBPROTOCOL);
    if !offered {
        hub.refused("no_subprotocol");
        return Err(refuse(StatusCode::BAD_REQUEST, "this server speaks the foxglove.websocket.v1 subprotocol only"));
    }
    if hub.client_count() >= hub.opts.max_clients {
        hub.refused("server_full");
        return Err(refuse(StatusCode::SERVICE_UNAVAILABLE, "too many viewers connected"));
    }
    resp.headers_mut().insert("sec-websocket-protocol", HeaderValue::from_static(SUBPROTOCOL));
    Ok(resp)
}

async fn serve(stream: TcpStream, addr: SocketAddr, hub: Arc<Hub>, mut stop: watch::Receiver<bool>) {
    let _ = stream.set_nodelay(true);
    let config = WebSocketConfig::default().max_message_size(Some(hub.opts.max_client_message_bytes)).max_frame_size(Some(hub.opts.max_client_message_bytes));
    let h = hub.clone();
    let accept = tokio_tungstenite::accept_hdr_async_with_config(stream, move |req: &Request, resp: Response| handshake_check(req, resp, &h), Some(config));
    let ws = match tokio::time::timeout(hub.opts.handshake_timeout, accept).await {
        Ok(Ok(ws)) => ws,
        Ok(Err(e)) => {
            hub.refused("bad_handshake");
            tracing::warn!(%addr, "viewer: handshake refused: {e}");
            return;
        }
        Err(_) => {
            hub.refused("handshake_timeout");
            tracing::warn!(%addr, "viewer: no handshake within {:?}: closed", hub.opts.handshake_timeout);
            return;
        }
    };
    // A second check: two handshakes may have passed the first at once.
    let Some((id, queue)) = hub.connect(addr) else {
        hub.refused("server_full");
        let (mut sink, _) = ws.split();
        let _ = sink.send(Message::Close(Some(CloseFrame { code: CloseCode::Again, reason: "too many viewers connected".into() }))).await;
        return;
    };
    tracing::info!(%addr, "viewer: client connected");
    let (mut sink, mut incoming) = ws.split();
    let writer = {
        let (queue, hub) = (queue.clone(), hub.clone());
        tokio::spawn(async move {
            loop {
                let Some(next) = queue.pop() else {
                    queue.ready.notified().await;
                    continue;
                };
                let msg = match next {
                    Outgoing::Text(t) => Message::text(t),
                    Outgoing::Binary(b) => Message::Binary(b),
                    Outgoing::Close(code, reason) => {
                        let _ = sink.send(Message::Close(Some(CloseFrame { code: CloseCode::from(code), reason: reason.into() }))).await;
                        return;
                    }
                };
                let n = match &msg {
                    Message::Binary(b) => b.len(),
                    Message::Text(t) => t.len(),
                    _ => 0,
                };
                if sink.send(msg).await.is_err() {
                    return;
                }
                hub.sent.fetch_add(1, Ordering::Relaxed);
                hub.bytes_sent.fetch_add(n as u64, Ordering::Relaxed);
            }
        })
    };
    loop {
        let msg = tokio::select! {
            m = incoming.next() => m,
            _ = stop.changed() => break,
        };
        let Some(msg) = msg else { break };
        match msg {
            Ok(Message::Text(t)) => match protocol::parse(t.as_str()) {
                Ok(ClientRequest::Subscribe(s)) => hub.subscribe(id, s),
                Ok(ClientRequest::Unsubscribe(ids)) => hub.unsubscribe(id, ids),
                Err(refusal) => {
                    violation(&hub, &queue, addr, refusal.kind(), &refusal.to_string());
                    break;
                }
            },
            Ok(Message::Binary(_)) => {
                violation(&hub, &queue, addr, "binary_message", "binary messages are not accepted (no client publishing or services)");
                break;
            }
            Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_)) => {}
            Ok(Message::Close(_)) => break,
            Err(e) => {
                // Oversized messages, bad frames, a reset connection.
                let kind = if matches!(e, tokio_tungstenite::tungstenite::Error::Capacity(_)) { "message_too_large" } else { "protocol_error" };
                violation(&hub, &queue, addr, kind, &e.to_string());
                break;
            }
        }
    }
    hub.disconnect(id);
    queue.close(1000, String::new());
    let _ = tokio::time::timeout(std::time::Duration::from_secs(1), writer).await;
}

fn violation(hub: &Hub, queue: &ClientQueue, addr: SocketAddr, kind: &str, why: &str) {
    hub.refused(kind);
    tracing::warn!(%addr, kind, "viewer: client disconnected: {why}");
    // A close frame's reason has at most 123 bytes.
    let mut end = why.len().min(120);
    while !why.is_char_boundary(end) {
        end -= 1;
    }
    let reason = why[..end].to_string();
    queue.close(u16::from(CloseCode::Policy), reason);
}
