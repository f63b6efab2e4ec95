//! Variable elimination on coordination graphs (in progress).
