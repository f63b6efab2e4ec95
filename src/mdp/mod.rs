//! Factored MDPs (in progress).
