//! One module per subcommand.

pub mod dataset;
pub mod labeler;
pub mod router;
