//! Environments (in progress).
