//! One module per subcommand.

pub mod check_config;
pub mod infer;
pub mod lift;
