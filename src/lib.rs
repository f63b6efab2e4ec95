//! # coordinated-rl
//!
//! Cooperative multiagent reinforcement learning on coordination graphs.
//!
//! *(crate docs are completed with the elimination engine)*
#![warn(missing_docs)]

pub mod elimination;
pub mod env;
pub mod error;
pub mod factor;
pub mod graph;
pub mod mdp;
pub mod uai;

pub use env::sysadmin::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};
pub use error::{Error, Result};
pub use factor::{Factor, MaxOut, VarId};
pub use graph::{CoordinationGraph, FactorId};
pub use mdp::{
    AgentId, ExactConfig, ExactSolver, FactoredMdp, FactoredMdpBuilder, Simulator, StateVar,
};
