//! `tf2_msgs`: the `/tf` and `/tf_static` message.

use serde::{Deserialize, Serialize};

use super::geometry_msgs::{TransformStamped, TRANSFORM_STAMPED};
use crate::description::{BaseType as B, Field};

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct TFMessage {
    pub transforms: Vec<TransformStamped>,
}

ros_message!(TFMessage, TF_MESSAGE, "tf2_msgs/msg/TFMessage", include_str!("../../msg/tf2_msgs/TFMessage.msg"), [
    Field::seq("transforms", B::Nested(&TRANSFORM_STAMPED)),
]);
