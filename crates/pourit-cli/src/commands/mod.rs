//! One module per subcommand.

pub mod bench;
pub mod check_config;
pub mod infer;
pub mod info;
pub mod lift;
pub mod make_session;
pub mod publish;
pub mod record;
pub mod replay;
pub mod scene;
pub mod status;
