//! Robot joint names as the UR ROS 2 driver and gazeline's MCAP episodes spell them.

/// The six UR joints of `actual_q`, in order, as the UR ROS 2 driver names them.
pub const UR_JOINT_NAMES: [&str; 6] = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
];
/// The joint of `/robot/joint_states` that carries the gripper closure in [0, 1] (0 open).
pub const GRIPPER_JOINT_NAME: &str = "gripper";
