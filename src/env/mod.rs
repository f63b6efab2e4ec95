//! Environments.
//!
//! - [`sysadmin`]: the SysAdmin network-administration benchmark (Guestrin, Koller & Parr 2001).
//! - [`firefighting`]: FireFightingGraph, a line of firefighters between burning houses
//!   (Oliehoek, Spaan, Whiteson & Vlassis 2008).

pub mod firefighting;
pub mod sysadmin;
