//! Memory caps: every learner, evaluator, sample collector and planner predicts its dominant
//! allocations from its configuration and the model, and refuses with
//! [`Error::ResourceLimit`] *before* allocating when they exceed the [`MemoryCap`] in force.
//!
//! One cap type serves every layer. Each config that allocates in proportion to its input
//! carries a `memory_cap` field (default [`MemoryCap::DEFAULT`], 4 GiB); the examples set them
//! all from one `--memory-cap` flag. The elimination engine's table cap
//! ([`crate::elimination::PlanOptions`]) is separate and unchanged.
//!
//! ```
//! use coordinated_rl::memory::{MemoryCap, MemoryEstimate};
//!
//! let cap = MemoryCap::from_bytes(1 << 20)?; // 1 MiB
//! let mut need = MemoryEstimate::new("LSTDQ matrix");
//! need.add::<f64>(1000 * 1000); // 8 MB
//! assert!(cap.check(&need).is_err());
//! assert!(MemoryCap::DEFAULT.check(&need).is_ok());
//! # Ok::<(), coordinated_rl::Error>(())
//! ```

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// A cap on the bytes a computation may allocate for its dominant buffers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct MemoryCap {
    bytes: u64,
}

impl MemoryCap {
    /// The default cap: 4 GiB.
    pub const DEFAULT: MemoryCap = MemoryCap { bytes: 4 << 30 };

    /// A cap of `bytes` bytes.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for 0.
    pub fn from_bytes(bytes: u64) -> Result<Self> {
        if bytes == 0 {
            return Err(Error::InvalidConfig {
                field: "MemoryCap".into(),
                value: "0".into(),
                reason: "must be at least 1 byte".into(),
            });
        }
        Ok(MemoryCap { bytes })
    }

    /// Parses a size such as `4G`, `512M`, `100k` or `123456` (bytes; suffixes k, M, G, T are
    /// powers of 1024, case-insensitive, an optional trailing `B` or `iB` is allowed).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the text when it is not such a size, is 0, or
    /// overflows 64 bits.
    pub fn parse(text: &str) -> Result<Self> {
        let bad = |reason: &str| Error::InvalidConfig {
            field: "MemoryCap".into(),
            value: text.into(),
            reason: reason.into(),
        };
        let t = text.trim();
        let lower = t.to_ascii_lowercase();
        let body = lower
            .strip_suffix("ib")
            .or_else(|| lower.strip_suffix('b'))
            .unwrap_or(&lower);
        let (digits, shift) = match body.chars().last() {
            Some('k') => (&body[..body.len() - 1], 10),
            Some('m') => (&body[..body.len() - 1], 20),
            Some('g') => (&body[..body.len() - 1], 30),
            Some('t') => (&body[..body.len() - 1], 40),
            _ => (body, 0),
        };
        let value: u64 = digits
            .trim()
            .parse()
            .map_err(|_| bad("expected a byte count with an optional suffix k, M, G or T"))?;
        let bytes = value
            .checked_mul(1u64 << shift)
            .ok_or_else(|| bad("overflows 64 bits"))?;
        MemoryCap::from_bytes(bytes).map_err(|_| bad("must be at least 1 byte"))
    }

    /// The cap in bytes.
    pub fn bytes(self) -> u64 {
        self.bytes
    }

    /// Refuses `need` when its total exceeds the cap (or overflowed).
    ///
    /// # Errors
    /// [`Error::ResourceLimit`] naming `need`'s label, its bytes and the cap.
    pub fn check(self, need: &MemoryEstimate) -> Result<()> {
        if need.bytes > u128::from(self.bytes) {
            return Err(Error::ResourceLimit {
                what: format!("{} (bytes)", need.what),
                needed: need.bytes,
                cap: u128::from(self.bytes),
            });
        }
        Ok(())
    }

    /// Shorthand: refuses `count` values of `T` labelled `what` above the cap.
    ///
    /// # Errors
    /// [`Error::ResourceLimit`] as [`check`](Self::check).
    pub fn check_elements<T>(self, what: &str, count: u128) -> Result<()> {
        let mut need = MemoryEstimate::new(what);
        need.add_u128::<T>(count);
        self.check(&need)
    }
}

impl Default for MemoryCap {
    fn default() -> Self {
        MemoryCap::DEFAULT
    }
}

impl std::fmt::Display for MemoryCap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} bytes", self.bytes)
    }
}

/// A predicted allocation: a label and a byte count accumulated in 128 bits (saturating, so
/// any product of input sizes is representable or saturates above every cap).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MemoryEstimate {
    what: String,
    bytes: u128,
}

impl MemoryEstimate {
    /// An empty estimate labelled `what` (the computation, e.g. "LSPI corpus").
    pub fn new(what: impl Into<String>) -> Self {
        MemoryEstimate {
            what: what.into(),
            bytes: 0,
        }
    }

    /// Adds `count` values of `T`.
    pub fn add<T>(&mut self, count: usize) -> &mut Self {
        self.add_u128::<T>(count as u128)
    }

    /// Adds `count` values of `T`, with `count` computed in 128 bits by the caller.
    pub fn add_u128<T>(&mut self, count: u128) -> &mut Self {
        let b = count.saturating_mul(std::mem::size_of::<T>() as u128);
        self.bytes = self.bytes.saturating_add(b);
        self
    }

    /// Adds raw bytes.
    pub fn add_bytes(&mut self, bytes: u128) -> &mut Self {
        self.bytes = self.bytes.saturating_add(bytes);
        self
    }

    /// The predicted bytes.
    pub fn bytes(&self) -> u128 {
        self.bytes
    }

    /// The label.
    pub fn what(&self) -> &str {
        &self.what
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_sizes() {
        assert_eq!(MemoryCap::parse("4G").unwrap().bytes(), 4 << 30);
        assert_eq!(MemoryCap::parse("512MiB").unwrap().bytes(), 512 << 20);
        assert_eq!(MemoryCap::parse("100k").unwrap().bytes(), 100 << 10);
        assert_eq!(MemoryCap::parse("123").unwrap().bytes(), 123);
        for bad in ["", "0", "x", "-1G", "99999999999999T", "1.5G"] {
            assert!(
                matches!(MemoryCap::parse(bad), Err(Error::InvalidConfig { .. })),
                "{bad}"
            );
        }
    }

    #[test]
    fn check_refuses_above_cap_and_saturates() {
        let cap = MemoryCap::from_bytes(800).unwrap();
        let mut need = MemoryEstimate::new("x");
        need.add::<f64>(100);
        assert!(cap.check(&need).is_ok());
        need.add::<u8>(1);
        match cap.check(&need) {
            Err(Error::ResourceLimit { needed, cap, what }) => {
                assert_eq!((needed, cap), (801, 800));
                assert!(what.contains('x'));
            }
            other => panic!("{other:?}"),
        }
        let mut huge = MemoryEstimate::new("y");
        huge.add_u128::<f64>(u128::MAX);
        assert_eq!(huge.bytes(), u128::MAX);
        assert!(MemoryCap::DEFAULT.check(&huge).is_err());
    }
}
