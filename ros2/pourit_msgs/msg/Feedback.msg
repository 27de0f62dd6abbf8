# The liquid-to-container feedback of one camera frame, as pourit's daemon publishes it on
# /pourit/feedback (the same content as the pourit.v1.Feedback protobuf of its own keys).
# Points and vectors are in the robot's base frame (header.frame_id), in metres.
# A value that is not known for this frame is NaN (floats) or -1 (skews, ages, inside_mouth).

# Why a frame gives no valid feedback (invalid_reason, predicted_from).
uint8 REASON_NONE=0
uint8 REASON_NO_LIQUID=1
uint8 REASON_EMPTY_MASK=2
uint8 REASON_NO_STREAM=3
uint8 REASON_DEGENERATE_GEOMETRY=4
uint8 REASON_NO_SOURCE_POSE=5
uint8 REASON_NO_TARGET_POSE=6
uint8 REASON_STALE_POSE=7
uint8 REASON_UNHEALTHY_POSE=8
uint8 REASON_EXTRAPOLATION_TOO_FAR=9

# How the landing point was found (landing_model).
uint8 LANDING_NONE=0
uint8 LANDING_OBSERVED=1
uint8 LANDING_PARABOLA=2
uint8 LANDING_LINEAR=3
uint8 LANDING_PREDICTED=4

# The stream track's state (track_state).
uint8 TRACK_NONE=0
uint8 TRACK_OBSERVED=1
uint8 TRACK_PREDICTED=2
uint8 TRACK_LOST=3

# stamp: the image's capture stamp; frame_id: the base frame.
std_msgs/Header header

bool valid
uint8 invalid_reason
float32 liquid_probability
uint32 mask_pixels

geometry_msgs/Point lowest_point
geometry_msgs/Point landing_point
uint8 landing_model
geometry_msgs/Point mouth_center
# Landing point minus mouth centre in the base frame's xy plane (z is 0).
geometry_msgs/Vector3 offset
# Distance from the landing point to the mouth centre (m).
float64 distance
# 1: the landing point is inside the target's mouth, 0: outside, -1: unknown.
int8 inside_mouth
float64 stream_length

# Time between the image and the pose it was paired with (ns).
int64 source_pose_skew_ns
int64 target_pose_skew_ns

uint8 track_state
# Time since the track's last observation (ns).
int64 track_since_observation_ns
geometry_msgs/Point track_landing_point
geometry_msgs/Point track_lowest_point
geometry_msgs/Vector3 track_landing_velocity
# Per-axis variance of the tracked landing point (m^2).
geometry_msgs/Vector3 track_landing_variance
bool track_gated
# The reason of the frame whose feedback the track predicted (REASON_*).
uint8 predicted_from
