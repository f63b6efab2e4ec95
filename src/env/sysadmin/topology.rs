//! SysAdmin's network topologies.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::mdp::AgentId;

/// Most machines a topology may have: 2^16 (65,536). Every layer above allocates per
/// machine (the parent lists here, CPTs, bases, simulator state), so a larger network is
/// refused with [`Error::ResourceLimit`] before anything is allocated for it.
pub const MAX_MACHINES: usize = 1 << 16;

/// The directed network: whose status at t influences whom at t + 1.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum Topology {
    /// Pa(0) = ∅, Pa(i) = {i − 1}. Needs n ≥ 1.
    Chain {
        /// Number of machines.
        n: usize,
    },
    /// One-way ring: Pa(i) = {(i − 1) mod n}. Needs n ≥ 2.
    Ring {
        /// Number of machines.
        n: usize,
    },
    /// Machine 0 is the server, Pa(0) = ∅; every other machine has Pa(j) = {0}. Needs n ≥ 1.
    Star {
        /// Number of machines.
        n: usize,
    },
    /// `rings` rings of 3 machines (n = 3·rings). Ring j is (h_j, m_j1, m_j2) =
    /// (3j, 3j + 1, 3j + 2) with Pa(m_j1) = {h_j}, Pa(m_j2) = {m_j1} and
    /// Pa(h_j) = {m_j2, h_{(j−1) mod rings}}: the heads form a one-way ring of their own (with
    /// one ring, Pa(h_0) = {m_02}, a single ring of 3). Needs rings ≥ 1.
    RingOfRings {
        /// Number of rings of 3.
        rings: usize,
    },
    /// A wheel: centre 0 with Pa(0) = ∅, rim machines 1..n−1 with Pa(i) = {0, previous rim
    /// machine} (the rim a one-way ring, machine 1's predecessor being n − 1). This wiring is
    /// our reading of the papers' "star and ring". Needs n ≥ 3.
    StarAndRing {
        /// Number of machines (centre included).
        n: usize,
    },
    /// Any directed graph: `parents[i]` lists Pa(i). Indices must be < n, distinct, and not i
    /// itself. Needs n ≥ 1.
    Custom {
        /// The parent list of every machine.
        parents: Vec<Vec<usize>>,
    },
}

impl Topology {
    /// A short name: "chain", "ring", "star", "ring-of-rings", "star-and-ring" or "custom".
    pub fn name(&self) -> &'static str {
        match self {
            Topology::Chain { .. } => "chain",
            Topology::Ring { .. } => "ring",
            Topology::Star { .. } => "star",
            Topology::RingOfRings { .. } => "ring-of-rings",
            Topology::StarAndRing { .. } => "star-and-ring",
            Topology::Custom { .. } => "custom",
        }
    }

    /// The number of machines (without validating).
    pub fn num_machines(&self) -> usize {
        match self {
            Topology::Chain { n }
            | Topology::Ring { n }
            | Topology::Star { n }
            | Topology::StarAndRing { n } => *n,
            Topology::RingOfRings { rings } => rings.saturating_mul(3),
            Topology::Custom { parents } => parents.len(),
        }
    }

    /// The parent set Pa(i) of every machine, each sorted ascending.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] when the size is too small for the topology, or a custom
    /// parent list names a missing machine, repeats a parent or makes a machine its own parent;
    /// [`Error::ResourceLimit`] for more than [`MAX_MACHINES`] machines (3 · rings for
    /// ring-of-rings, computed without overflow).
    ///
    /// # Examples
    /// ```
    /// use coordinated_rl::env::sysadmin::Topology;
    /// use coordinated_rl::mdp::AgentId;
    /// let pa = Topology::Ring { n: 3 }.parent_sets()?;
    /// assert_eq!(pa[0], vec![AgentId::new(2)]);
    /// assert!(Topology::RingOfRings { rings: 0 }.parent_sets().is_err());
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn parent_sets(&self) -> Result<Vec<Vec<AgentId>>> {
        let machines = match self {
            Topology::RingOfRings { rings } => (*rings as u128) * 3,
            other => other.num_machines() as u128,
        };
        if machines > MAX_MACHINES as u128 {
            return Err(Error::ResourceLimit {
                what: format!("machines of the {} topology", self.name()),
                needed: machines,
                cap: MAX_MACHINES as u128,
            });
        }
        let too_small = |name: &str, value: usize, min: usize, what: &str| Error::InvalidConfig {
            field: name.into(),
            value: value.to_string(),
            reason: format!("the {} topology needs {what} >= {min}", self.name()),
        };
        let raw: Vec<Vec<usize>> = match self {
            Topology::Chain { n } => {
                if *n < 1 {
                    return Err(too_small("n", *n, 1, "n"));
                }
                (0..*n)
                    .map(|i| if i == 0 { vec![] } else { vec![i - 1] })
                    .collect()
            }
            Topology::Ring { n } => {
                if *n < 2 {
                    return Err(too_small("n", *n, 2, "n"));
                }
                (0..*n).map(|i| vec![(i + n - 1) % n]).collect()
            }
            Topology::Star { n } => {
                if *n < 1 {
                    return Err(too_small("n", *n, 1, "n"));
                }
                (0..*n)
                    .map(|i| if i == 0 { vec![] } else { vec![0] })
                    .collect()
            }
            Topology::RingOfRings { rings } => {
                let k = *rings;
                if k < 1 {
                    return Err(too_small("rings", k, 1, "rings"));
                }
                let mut pa = vec![Vec::new(); 3 * k];
                for j in 0..k {
                    let (h, m1, m2) = (3 * j, 3 * j + 1, 3 * j + 2);
                    pa[m1] = vec![h];
                    pa[m2] = vec![m1];
                    pa[h] = if k == 1 {
                        vec![m2]
                    } else {
                        vec![m2, 3 * ((j + k - 1) % k)]
                    };
                }
                pa
            }
            Topology::StarAndRing { n } => {
                if *n < 3 {
                    return Err(too_small("n", *n, 3, "n"));
                }
                (0..*n)
                    .map(|i| match i {
                        0 => vec![],
                        1 => vec![0, n - 1],
                        _ => vec![0, i - 1],
                    })
                    .collect()
            }
            Topology::Custom { parents } => {
                let n = parents.len();
                if n < 1 {
                    return Err(too_small("n", n, 1, "n"));
                }
                for (i, pa) in parents.iter().enumerate() {
                    for (pos, &p) in pa.iter().enumerate() {
                        let bad = if p >= n {
                            Some(format!(
                                "machine {i} has parent {p}, but there are {n} machines"
                            ))
                        } else if p == i {
                            Some(format!("machine {i} is its own parent"))
                        } else if pa[..pos].contains(&p) {
                            Some(format!("machine {i} lists parent {p} twice"))
                        } else {
                            None
                        };
                        if let Some(reason) = bad {
                            return Err(Error::InvalidConfig {
                                field: format!("parents[{i}]"),
                                value: format!("{pa:?}"),
                                reason,
                            });
                        }
                    }
                }
                parents.clone()
            }
        };
        Ok(raw
            .into_iter()
            .map(|mut pa| {
                pa.sort_unstable();
                pa.into_iter().map(AgentId::new).collect()
            })
            .collect())
    }
}
