//! Episode MCAP files (owned by the simulator work; see docs/episode-format.md).
