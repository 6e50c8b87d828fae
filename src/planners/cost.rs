//! The single-agent planners' unit-cost arithmetic: one "infinite" cost that A* and D*
//! Lite share, so that a cost one of them reports compares with the other's.

/// Infinite cost (far from `u32::MAX` so sums cannot wrap).
pub const INF: u32 = u32::MAX / 4;
