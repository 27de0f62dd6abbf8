//! Where copies of the daemon's messages go besides Zenoh: the `--record` session and the live
//! view (`--viewer`), in the frame loop's order. Both take a message without waiting (a full recorder queue or a slow viewer
//! drops and counts), so neither can slow the control path, and both get the same messages with
//! the same topics and schemas.

use std::sync::Arc;

use pourit_session::topics::SchemaDef;
use pourit_session::writer::OutMessage;
use pourit_viewer::Viewer;

use crate::recorder::RecordTx;

#[derive(Clone, Default)]
pub struct Tap {
    pub record: Option<RecordTx>,
    pub viewer: Option<Arc<Viewer>>,
}

impl Tap {
    /// A message on its topic's own schema.
    pub fn send(&self, m: &OutMessage) {
        if let Some(v) = &self.viewer {
            v.send(m.topic.name(), &m.topic.schema(), m.log_time, &m.data);
        }
        if let Some(r) = &self.record {
            r.send(m.clone());
        }
    }

    /// A message with `schema` when it is not the topic's own (a `foxglove.RawImage` on
    /// `/camera/image`).
    pub fn send_as(&self, m: OutMessage, schema: Option<SchemaDef>) {
        if let Some(v) = &self.viewer {
            let own;
            let s = match &schema {
                Some(s) => s,
                None => {
                    own = m.topic.schema();
                    &own
                }
            };
            v.send(m.topic.name(), s, m.log_time, &m.data);
        }
        if let Some(r) = &self.record {
            r.send_as(m, schema);
        }
    }

    /// A message for the recording only (the loop's events).
    pub fn record(&self, m: OutMessage) {
        if let Some(r) = &self.record {
            r.send(m);
        }
    }
}
