//! Environments.
//!
//! - [`sysadmin`]: the SysAdmin network-administration benchmark (Guestrin, Koller & Parr 2001).

pub mod sysadmin;
