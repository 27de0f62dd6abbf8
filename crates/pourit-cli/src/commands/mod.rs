//! One module per subcommand.

pub mod bench;
pub mod check_config;
pub mod infer;
pub mod lift;
pub mod scene;
