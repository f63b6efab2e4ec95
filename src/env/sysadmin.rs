//! SysAdmin: a network of machines, each run by one agent (Guestrin, Koller & Parr, 2001;
//! Guestrin, Lagoudakis & Parr, 2002).
//!
//! Machine i has a status S_i ∈ {Good, Faulty, Dead} and a load L_i ∈ {Idle, Loaded, Success};
//! its agent chooses Noop or Reboot. A machine's failures are made more likely by failed
//! parents in a directed network ([`Topology`]); a completed job pays 1. The state space has 9^n
//! states and 2^n joint actions; the initial state has every machine (Good, Success).
//!
//! # Transition model (one slice of a dynamic Bayesian network)
//! With k_i = |Pa(i)|, nF_i and nD_i the numbers of parents Faulty and Dead at time t and
//! bonus_i = (p_fail_bonus·nF_i + p_dead_bonus·nD_i) / k_i (0 when k_i = 0):
//! - status: Reboot → Good; Noop from Good → Faulty w.p. min(1, p_fail_base + bonus_i);
//!   Noop from Faulty → Dead w.p. min(1, p_dead_base + bonus_i); Dead stays Dead.
//! - load (given the *current* status): Reboot → Idle; Dead → Idle; Idle → Loaded w.p.
//!   p_job_arrival; Loaded → Success w.p. p_done_good (Good) or p_done_faulty (Faulty);
//!   Success → Idle.
//! - reward R_i(x) = success_reward when L_i = Success (the job completed on the previous step).
//!
//! # State layout
//! A state is a `Vec<usize>` of length 2n: `state[2i]` is S_i ([`Status`] as an index),
//! `state[2i + 1]` is L_i ([`Load`]); state variable `StateVar(2i)` is S_i and `StateVar(2i+1)`
//! is L_i in [`SysAdmin::to_factored_mdp`]. Action 0 is Noop, 1 is Reboot.
//!
//! [`SysAdmin`] is a dedicated [`Simulator`] (3–4 times faster than sampling the CPTs
//! of the equivalent [`FactoredMdp`], and equal to it in distribution).

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::mdp::{
    AgentId, FactoredMdp, FactoredMdpBuilder, Policy, Simulator, StateVar, StepStatus,
};

/// A machine's status.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Status {
    /// Working normally (index 0).
    Good = 0,
    /// Working, but slower and likely to die (index 1).
    Faulty = 1,
    /// Not working until rebooted (index 2).
    Dead = 2,
}

/// A machine's load.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Load {
    /// No job (index 0).
    Idle = 0,
    /// Running a job (index 1).
    Loaded = 1,
    /// A job completed on the previous step ("process successful", index 2).
    Success = 2,
}

/// Index of the Noop action.
pub const NOOP: usize = 0;
/// Index of the Reboot action.
pub const REBOOT: usize = 1;

const GOOD: usize = Status::Good as usize;
const FAULTY: usize = Status::Faulty as usize;
const DEAD: usize = Status::Dead as usize;
const SUCCESS: usize = Load::Success as usize;

/// The numbers of the SysAdmin model.
///
/// Defaults (the spec's): `p_fail_base = 0.05`, `p_fail_bonus = 0.0`, `p_dead_base = 0.05`,
/// `p_dead_bonus = 0.30`, `p_job_arrival = 0.5`, `p_done_good = 0.5`, `p_done_faulty = 0.25`,
/// `success_reward = 1.0`, `discount = 0.95`.
///
/// The structure and the load numbers are the papers'; the four status numbers are not
/// published in any source we could read, so their defaults are *our choice*.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SysAdminParams {
    /// Base probability that a Good machine becomes Faulty under Noop (our choice: 0.05).
    pub p_fail_base: f64,
    /// Weight of Faulty parents in the failure bonus (our choice: 0.0).
    pub p_fail_bonus: f64,
    /// Base probability that a Faulty machine dies under Noop (our choice: 0.05).
    pub p_dead_base: f64,
    /// Weight of Dead parents in the failure bonus (our choice: 0.30).
    pub p_dead_bonus: f64,
    /// Probability that a job arrives on an Idle machine (0.5).
    pub p_job_arrival: f64,
    /// Probability that a Good machine completes its job (0.5).
    pub p_done_good: f64,
    /// Probability that a Faulty machine completes its job (0.25).
    pub p_done_faulty: f64,
    /// Reward of a machine whose load is Success (1.0).
    pub success_reward: f64,
    /// Discount factor γ (0.95).
    pub discount: f64,
}

impl Default for SysAdminParams {
    fn default() -> Self {
        SysAdminParams {
            p_fail_base: 0.05,
            p_fail_bonus: 0.0,
            p_dead_base: 0.05,
            p_dead_bonus: 0.30,
            p_job_arrival: 0.5,
            p_done_good: 0.5,
            p_done_faulty: 0.25,
            success_reward: 1.0,
            discount: 0.95,
        }
    }
}

impl SysAdminParams {
    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] naming the first probability outside [0, 1] (or NaN), a
    /// non-finite reward, or a discount outside [0, 1).
    pub fn validate(&self) -> Result<()> {
        let probs = [
            ("p_fail_base", self.p_fail_base),
            ("p_fail_bonus", self.p_fail_bonus),
            ("p_dead_base", self.p_dead_base),
            ("p_dead_bonus", self.p_dead_bonus),
            ("p_job_arrival", self.p_job_arrival),
            ("p_done_good", self.p_done_good),
            ("p_done_faulty", self.p_done_faulty),
        ];
        for (name, p) in probs {
            if !(0.0..=1.0).contains(&p) {
                return Err(Error::InvalidParameter {
                    name: name.into(),
                    value: p.to_string(),
                    reason: "a probability must lie in [0, 1]".into(),
                });
            }
        }
        if !self.success_reward.is_finite() {
            return Err(Error::InvalidParameter {
                name: "success_reward".into(),
                value: self.success_reward.to_string(),
                reason: "must be finite".into(),
            });
        }
        if !(0.0..1.0).contains(&self.discount) {
            return Err(Error::InvalidParameter {
                name: "discount".into(),
                value: self.discount.to_string(),
                reason: "must lie in [0, 1)".into(),
            });
        }
        Ok(())
    }

    /// bonus = (p_fail_bonus·nF + p_dead_bonus·nD) / k, 0 when k = 0.
    #[inline]
    fn bonus(&self, n_faulty: usize, n_dead: usize, k: usize) -> f64 {
        if k == 0 {
            0.0
        } else {
            (self.p_fail_bonus * n_faulty as f64 + self.p_dead_bonus * n_dead as f64) / k as f64
        }
    }

    /// P(Good → Faulty) under Noop with nF Faulty and nD Dead parents out of k.
    #[inline]
    pub fn p_become_faulty(&self, n_faulty: usize, n_dead: usize, k: usize) -> f64 {
        (self.p_fail_base + self.bonus(n_faulty, n_dead, k)).min(1.0)
    }

    /// P(Faulty → Dead) under Noop with nF Faulty and nD Dead parents out of k.
    #[inline]
    pub fn p_become_dead(&self, n_faulty: usize, n_dead: usize, k: usize) -> f64 {
        (self.p_dead_base + self.bonus(n_faulty, n_dead, k)).min(1.0)
    }

    /// The distribution of S'_i (indexed by [`Status`]) given S_i, A_i and the parents' counts.
    pub fn status_distribution(
        &self,
        status: Status,
        action: usize,
        n_faulty: usize,
        n_dead: usize,
        k: usize,
    ) -> [f64; 3] {
        if action == REBOOT {
            return [1.0, 0.0, 0.0];
        }
        match status {
            Status::Good => {
                let p = self.p_become_faulty(n_faulty, n_dead, k);
                [1.0 - p, p, 0.0]
            }
            Status::Faulty => {
                let p = self.p_become_dead(n_faulty, n_dead, k);
                [0.0, 1.0 - p, p]
            }
            Status::Dead => [0.0, 0.0, 1.0],
        }
    }

    /// The distribution of L'_i (indexed by [`Load`]) given L_i, the *current* S_i and A_i.
    pub fn load_distribution(&self, load: Load, status: Status, action: usize) -> [f64; 3] {
        if action == REBOOT || status == Status::Dead {
            return [1.0, 0.0, 0.0];
        }
        match load {
            Load::Idle => [1.0 - self.p_job_arrival, self.p_job_arrival, 0.0],
            Load::Loaded => {
                let p = if status == Status::Good {
                    self.p_done_good
                } else {
                    self.p_done_faulty
                };
                [0.0, 1.0 - p, p]
            }
            Load::Success => [1.0, 0.0, 0.0],
        }
    }
}

impl Status {
    /// The status with index `i` (0 Good, 1 Faulty, 2 Dead).
    pub fn from_index(i: usize) -> Option<Status> {
        [Status::Good, Status::Faulty, Status::Dead].get(i).copied()
    }
}

impl Load {
    /// The load with index `i` (0 Idle, 1 Loaded, 2 Success).
    pub fn from_index(i: usize) -> Option<Load> {
        [Load::Idle, Load::Loaded, Load::Success].get(i).copied()
    }
}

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
    /// [`Error::InvalidParameter`] when the size is too small for the topology, or a custom
    /// parent list names a missing machine, repeats a parent or makes a machine its own parent.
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
        let too_small =
            |name: &str, value: usize, min: usize, what: &str| Error::InvalidParameter {
                name: name.into(),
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
                if k > usize::MAX / 3 {
                    return Err(Error::InvalidParameter {
                        name: "rings".into(),
                        value: k.to_string(),
                        reason: "too many rings".into(),
                    });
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
                            return Err(Error::InvalidParameter {
                                name: format!("parents[{i}]"),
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

/// Largest status CPT [`SysAdmin::to_factored_mdp`] builds (entries); 3^(k+1)·2·3 for k parents.
const MAX_CPT_ENTRIES: usize = 1 << 24;

/// A validated SysAdmin instance: a topology and its parameters. It is a fast [`Simulator`]
/// and converts to the equivalent [`FactoredMdp`].
///
/// # Examples
/// ```
/// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};
/// use coordinated_rl::mdp::{Policy, Simulator};
/// use rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
/// let env = SysAdmin::new(Topology::Star { n: 4 }, SysAdminParams::default())?;
/// let mut rng = Xoshiro256PlusPlus::seed_from_u64(42);
/// let mut x = env.reset(&mut rng);
/// let (mut next, mut r, mut a) = (x.clone(), vec![0.0; 4], vec![0; 4]);
/// let mut total = 0.0;
/// for _ in 0..100 {
///     SysAdminPolicy::RebootWhenDead.act(&x, &mut a, &mut rng);
///     env.step_into(&x, &a, &mut next, &mut r, &mut rng)?;
///     total += r.iter().sum::<f64>();
///     std::mem::swap(&mut x, &mut next);
/// }
/// assert!(total > 0.0);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct SysAdmin {
    topology: Topology,
    params: SysAdminParams,
    parents: Vec<Vec<AgentId>>,
    /// Per machine: where its parents' status slots are in `parent_flat`, and its table.
    machines: Vec<MachineInfo>,
    /// State positions (2p) of every machine's parents, concatenated.
    parent_flat: Vec<usize>,
    action_counts: Vec<usize>,
    /// For k ≤ MAX_TABLED_PARENTS parents: P(status advances) indexed by (S_i, nF, nD),
    /// the tables for k = 0, 1, … concatenated.
    status_advance: Vec<u64>,
    /// P(load advances) indexed by (L_i, S_i) under Noop, as a threshold.
    load_advance: [u64; 9],
}

/// What the simulator's inner loop needs about one machine, in one place.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
struct MachineInfo {
    pa_start: usize,
    pa_end: usize,
    /// Offset of its (S_i, nF, nD) table in `status_advance`, or `usize::MAX` past
    /// `MAX_TABLED_PARENTS` parents.
    table: usize,
}

/// The integer form of the test `u < p` for rand's uniform f64 `u = (x >> 11) · 2^-53`:
/// `u < p` exactly when `x >> 11 < ceil(p · 2^53)` (p · 2^53 is exact in f64). Comparing
/// integers saves a conversion per draw and draws exactly the same outcomes.
#[inline]
fn threshold(p: f64) -> u64 {
    (p * (1u64 << 53) as f64).ceil() as u64
}

/// In-degrees up to which the status probabilities are tabulated.
const MAX_TABLED_PARENTS: usize = 8;

impl SysAdmin {
    /// Validates the topology and parameters.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] from [`Topology::parent_sets`] or
    /// [`SysAdminParams::validate`].
    pub fn new(topology: Topology, params: SysAdminParams) -> Result<Self> {
        params.validate()?;
        let parents = topology.parent_sets()?;
        // The tables hold the values of the same functions the CPTs are built from, so the
        // simulator and the factored model agree to the last bit.
        let mut status_advance = Vec::new();
        let mut table_offsets = Vec::with_capacity(MAX_TABLED_PARENTS + 1);
        for k in 0..=MAX_TABLED_PARENTS {
            table_offsets.push(status_advance.len());
            for s in [GOOD, FAULTY, DEAD] {
                for nf in 0..=k {
                    for nd in 0..=k {
                        status_advance.push(threshold(Self::advance_prob(&params, s, nf, nd, k)));
                    }
                }
            }
        }
        let mut machines = Vec::with_capacity(parents.len());
        let mut parent_flat = Vec::new();
        for pa in &parents {
            let pa_start = parent_flat.len();
            parent_flat.extend(pa.iter().map(|p| 2 * p.index()));
            machines.push(MachineInfo {
                pa_start,
                pa_end: parent_flat.len(),
                table: table_offsets.get(pa.len()).copied().unwrap_or(usize::MAX),
            });
        }
        let mut load_advance = [0u64; 9];
        for l in [Load::Idle, Load::Loaded, Load::Success] {
            for st in [Status::Good, Status::Faulty, Status::Dead] {
                let d = params.load_distribution(l, st, NOOP);
                load_advance[3 * l as usize + st as usize] = threshold(match l {
                    Load::Idle => d[1],
                    Load::Loaded => d[2],
                    Load::Success => 0.0,
                });
            }
        }
        Ok(SysAdmin {
            status_advance,
            load_advance,
            action_counts: vec![2; parents.len()],
            topology,
            params,
            parents,
            machines,
            parent_flat,
        })
    }

    /// Number of machines (= agents).
    pub fn num_machines(&self) -> usize {
        self.parents.len()
    }

    /// The parameters.
    pub fn params(&self) -> &SysAdminParams {
        &self.params
    }

    /// The topology.
    pub fn topology(&self) -> &Topology {
        &self.topology
    }

    /// Pa(i) for every machine, sorted.
    pub fn parent_sets(&self) -> &[Vec<AgentId>] {
        &self.parents
    }

    /// The directed edges p → i (p ∈ Pa(i)), ordered by i then p.
    pub fn edges(&self) -> Vec<(AgentId, AgentId)> {
        self.parents
            .iter()
            .enumerate()
            .flat_map(|(i, pa)| pa.iter().map(move |&p| (p, AgentId::new(i))))
            .collect()
    }

    /// The undirected network: for every machine its neighbours (parents and children), sorted
    /// and without repeats — the agents' neighbourhood used by distributed baselines and pair
    /// bases.
    pub fn neighbourhood(&self) -> Vec<Vec<AgentId>> {
        let mut nb: Vec<Vec<AgentId>> = self.parents.clone();
        for (i, pa) in self.parents.iter().enumerate() {
            for p in pa {
                nb[p.index()].push(AgentId::new(i));
            }
        }
        for list in &mut nb {
            list.sort_unstable();
            list.dedup();
        }
        nb
    }

    /// The state variable of S_i.
    pub fn status_var(machine: AgentId) -> StateVar {
        StateVar::new(2 * machine.index())
    }

    /// The state variable of L_i.
    pub fn load_var(machine: AgentId) -> StateVar {
        StateVar::new(2 * machine.index() + 1)
    }

    /// The initial state: every machine (Good, Success).
    pub fn initial_state(&self) -> Vec<usize> {
        let mut x = Vec::with_capacity(2 * self.num_machines());
        for _ in 0..self.num_machines() {
            x.push(GOOD);
            x.push(SUCCESS);
        }
        x
    }

    /// The equivalent factored MDP: state variables S_0, L_0, S_1, L_1, … (see the module
    /// docs), one agent per machine with actions (Noop, Reboot), the CPTs of the spec
    /// (S'_i over (S_i, S_Pa(i); A_i), L'_i over (L_i, S_i; A_i)), and one local reward per
    /// agent over L_i.
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] when a machine has so many parents that its status CPT
    /// would exceed 2^24 entries.
    pub fn to_factored_mdp(&self) -> Result<FactoredMdp> {
        let p = &self.params;
        let mut b = FactoredMdpBuilder::new(p.discount);
        let n = self.num_machines();
        for i in 0..n {
            b.add_state_var(format!("status[{i}]"), 3);
            b.add_state_var(format!("load[{i}]"), 3);
        }
        for i in 0..n {
            b.add_agent(format!("machine[{i}]"), 2);
        }
        for (i, pa) in self.parents.iter().enumerate() {
            let k = pa.len();
            let entries = u32::try_from(k + 1)
                .ok()
                .and_then(|e| 3usize.checked_pow(e))
                .and_then(|r| r.checked_mul(6));
            if entries.is_none_or(|e| e > MAX_CPT_ENTRIES) {
                return Err(Error::InvalidParameter {
                    name: format!("parents[{i}]"),
                    value: format!("{k} parents"),
                    reason: format!("the status CPT would exceed {MAX_CPT_ENTRIES} entries"),
                });
            }
            let me = AgentId::new(i);
            let mut sp = vec![Self::status_var(me)];
            sp.extend(pa.iter().map(|&q| Self::status_var(q)));
            b.set_transition_fn(Self::status_var(me), sp, vec![me], |s, a, row| {
                let n_faulty = s[1..].iter().filter(|&&x| x == FAULTY).count();
                let n_dead = s[1..].iter().filter(|&&x| x == DEAD).count();
                let status = Status::from_index(s[0]).unwrap_or(Status::Good);
                row.copy_from_slice(&p.status_distribution(status, a[0], n_faulty, n_dead, k));
            })?;
            b.set_transition_fn(
                Self::load_var(me),
                vec![Self::load_var(me), Self::status_var(me)],
                vec![me],
                |s, a, row| {
                    let load = Load::from_index(s[0]).unwrap_or(Load::Idle);
                    let status = Status::from_index(s[1]).unwrap_or(Status::Good);
                    row.copy_from_slice(&p.load_distribution(load, status, a[0]));
                },
            )?;
            b.add_reward(
                me,
                vec![Self::load_var(me)],
                vec![],
                vec![0.0, 0.0, p.success_reward],
            );
        }
        b.set_initial_state(self.initial_state());
        b.build()
    }

    /// The utopic value per agent: the discounted value from the initial state (Good, Success)
    /// if machines never failed. Status then stays Good, Noop is optimal (Reboot only loses the
    /// job), and each machine's load is the Markov chain Idle → Loaded (p_job_arrival) →
    /// Success (p_done_good) → Idle; its value solves the 3 × 3 system (I − γP) v = r exactly.
    pub fn utopic_value_per_agent(&self) -> f64 {
        let (p, r) = self.utopic_chain();
        let g = self.params.discount;
        // (I − γP) v = r by Gaussian elimination with partial pivoting; I − γP is strictly
        // diagonally dominant for γ < 1, so it is non-singular.
        let mut m = [[0.0f64; 4]; 3];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = if i == j { 1.0 } else { 0.0 } - g * p[i][j];
            }
            m[i][3] = r[i];
        }
        for c in 0..3 {
            let piv = (c..3)
                .max_by(|&a, &b| m[a][c].abs().total_cmp(&m[b][c].abs()))
                .unwrap_or(c);
            m.swap(c, piv);
            for rr in 0..3 {
                if rr != c {
                    let f = m[rr][c] / m[c][c];
                    let pivot_row = m[c];
                    for (x, &y) in m[rr].iter_mut().zip(&pivot_row).skip(c) {
                        *x -= f * y;
                    }
                }
            }
        }
        m[SUCCESS][3] / m[SUCCESS][SUCCESS]
    }

    /// As [`SysAdmin::utopic_value_per_agent`], over the first `horizon` steps
    /// (Σ_{t<horizon} γ^t E\[R_t\]), by backward recursion.
    pub fn utopic_value_per_agent_horizon(&self, horizon: usize) -> f64 {
        let (p, r) = self.utopic_chain();
        let g = self.params.discount;
        let mut v = [0.0f64; 3];
        for _ in 0..horizon {
            let mut next = [0.0; 3];
            for i in 0..3 {
                next[i] = r[i] + g * (0..3).map(|j| p[i][j] * v[j]).sum::<f64>();
            }
            v = next;
        }
        v[SUCCESS]
    }

    fn utopic_chain(&self) -> ([[f64; 3]; 3], [f64; 3]) {
        let p = &self.params;
        let mut chain = [[0.0; 3]; 3];
        for load in [Load::Idle, Load::Loaded, Load::Success] {
            chain[load as usize] = p.load_distribution(load, Status::Good, NOOP);
        }
        (chain, [0.0, 0.0, p.success_reward])
    }

    /// P(status advances by one under Noop): Good → Faulty, Faulty → Dead; 0 for Dead.
    fn advance_prob(p: &SysAdminParams, s: usize, nf: usize, nd: usize, k: usize) -> f64 {
        match s {
            GOOD => p.p_become_faulty(nf, nd, k),
            FAULTY => p.p_become_dead(nf, nd, k),
            _ => 0.0,
        }
    }

    #[inline]
    fn status_advance_threshold(&self, m: &MachineInfo, s: usize, state: &[usize]) -> u64 {
        let (mut nf, mut nd) = (0, 0);
        for &q in &self.parent_flat[m.pa_start..m.pa_end] {
            let ps = state[q];
            nf += (ps == FAULTY) as usize;
            nd += (ps == DEAD) as usize;
        }
        let k = m.pa_end - m.pa_start;
        match self
            .status_advance
            .get(m.table + (s * (k + 1) + nf) * (k + 1) + nd)
        {
            Some(&p) if m.table != usize::MAX => p,
            _ => threshold(Self::advance_prob(&self.params, s, nf, nd, k)),
        }
    }
}

fn invalid(reason: String) -> Error {
    Error::InvalidAssignment { reason }
}

/// The dedicated simulator: one pass over the machines, two uniform draws per machine. The
/// episode never ends by itself.
impl Simulator for SysAdmin {
    type State = Vec<usize>;

    fn num_agents(&self) -> usize {
        self.num_machines()
    }

    fn action_counts(&self) -> &[usize] {
        &self.action_counts
    }

    fn reset<R: Rng + ?Sized>(&self, _rng: &mut R) -> Vec<usize> {
        self.initial_state()
    }

    fn step_into<R: Rng + ?Sized>(
        &self,
        state: &Vec<usize>,
        joint_action: &[usize],
        next_state: &mut Vec<usize>,
        rewards: &mut [f64],
        rng: &mut R,
    ) -> Result<StepStatus> {
        let n = self.num_machines();
        if state.len() != 2 * n || joint_action.len() != n || rewards.len() != n {
            return Err(invalid(format!(
                "SysAdmin with {n} machines needs a state of length {}, {n} actions and {n} reward slots; got {}, {} and {}",
                2 * n,
                state.len(),
                joint_action.len(),
                rewards.len()
            )));
        }
        next_state.resize(2 * n, 0);
        let p = &self.params;
        let iter = state
            .chunks_exact(2)
            .zip(next_state.chunks_exact_mut(2))
            .zip(joint_action.iter().zip(rewards.iter_mut()))
            .zip(&self.machines)
            .enumerate();
        for (i, (((x, y), (&a, r)), m)) in iter {
            let (s, l) = (x[0], x[1]);
            if s > DEAD || l > SUCCESS || a > REBOOT {
                return Err(invalid(format!(
                    "machine {i}: status {s}, load {l}, action {a} (statuses and loads are < 3, actions < 2)"
                )));
            }
            *r = if l == SUCCESS { p.success_reward } else { 0.0 };
            // Two uniforms per machine whatever happens, and the outcome computed without
            // data-dependent branches: the random comparisons are unpredictable, and a
            // mispredicted branch costs more than a draw.
            let u_status = rng.next_u64() >> 11;
            let u_load = rng.next_u64() >> 11;
            let noop = (a == NOOP) as usize;
            let p_status = self.status_advance_threshold(m, s, state);
            // Good -> Faulty and Faulty -> Dead both advance the status by one; Dead (whose
            // advance probability is 0) stays.
            y[0] = noop * (s + (u_status < p_status) as usize);
            // Idle -> Loaded and Loaded -> Success advance the load by one; Success, a dead
            // machine and a reboot give Idle.
            let p_load = self.load_advance[3 * l + s];
            let keep = noop * (s != DEAD && l != SUCCESS) as usize;
            y[1] = keep * (l + (u_load < p_load) as usize);
        }
        Ok(StepStatus::default())
    }
}

/// The reference policies of the papers' plots.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[non_exhaustive]
pub enum SysAdminPolicy {
    /// Always Noop.
    NeverReboot,
    /// Reboot a machine when it is Dead.
    RebootWhenDead,
    /// Reboot a machine when it is Faulty or Dead.
    RebootWhenFaultyOrDead,
    /// Each agent picks Noop or Reboot with probability 1/2.
    UniformRandom,
}

impl SysAdminPolicy {
    /// The action a deterministic policy takes on a machine with status `status` (`None` for
    /// [`SysAdminPolicy::UniformRandom`]).
    pub fn machine_action(self, status: Status) -> Option<usize> {
        match self {
            SysAdminPolicy::NeverReboot => Some(NOOP),
            SysAdminPolicy::RebootWhenDead => {
                Some(if status == Status::Dead { REBOOT } else { NOOP })
            }
            SysAdminPolicy::RebootWhenFaultyOrDead => {
                Some(if status == Status::Good { NOOP } else { REBOOT })
            }
            SysAdminPolicy::UniformRandom => None,
        }
    }

    /// Writes the joint action of a deterministic policy for a SysAdmin `state` into
    /// `joint_action` (one entry per machine).
    ///
    /// # Errors
    /// [`Error::InvalidParameter`] for [`SysAdminPolicy::UniformRandom`];
    /// [`Error::InvalidAssignment`] when `state` is not 2 values per entry of `joint_action`
    /// or holds an invalid status.
    pub fn deterministic_action(self, state: &[usize], joint_action: &mut [usize]) -> Result<()> {
        if state.len() != 2 * joint_action.len() {
            return Err(invalid(format!(
                "state of length {} for {} machines",
                state.len(),
                joint_action.len()
            )));
        }
        for (i, (a, x)) in joint_action
            .iter_mut()
            .zip(state.chunks_exact(2))
            .enumerate()
        {
            let status = Status::from_index(x[0])
                .ok_or_else(|| invalid(format!("machine {i} has status {}", x[0])))?;
            *a = self
                .machine_action(status)
                .ok_or_else(|| Error::InvalidParameter {
                    name: "policy".into(),
                    value: "UniformRandom".into(),
                    reason: "the policy is not deterministic".into(),
                })?;
        }
        Ok(())
    }
}

impl Policy<[usize]> for SysAdminPolicy {
    fn act<R: Rng + ?Sized>(&self, state: &[usize], joint_action: &mut [usize], rng: &mut R) {
        for (i, a) in joint_action.iter_mut().enumerate() {
            let status = state
                .get(2 * i)
                .and_then(|&s| Status::from_index(s))
                .unwrap_or(Status::Good);
            *a = match self.machine_action(status) {
                Some(a) => a,
                None => rng.random_range(0..2),
            };
        }
    }
}

impl Policy<Vec<usize>> for SysAdminPolicy {
    fn act<R: Rng + ?Sized>(&self, state: &Vec<usize>, joint_action: &mut [usize], rng: &mut R) {
        Policy::<[usize]>::act(self, state.as_slice(), joint_action, rng);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate() {
        SysAdminParams::default().validate().unwrap();
        let bad = SysAdminParams {
            p_dead_bonus: 1.5,
            ..SysAdminParams::default()
        };
        assert!(
            matches!(bad.validate(), Err(Error::InvalidParameter { name, .. }) if name == "p_dead_bonus")
        );
    }

    #[test]
    fn neighbourhood_is_symmetric() {
        let env = SysAdmin::new(Topology::StarAndRing { n: 5 }, SysAdminParams::default()).unwrap();
        let nb = env.neighbourhood();
        for (i, list) in nb.iter().enumerate() {
            for j in list {
                assert!(nb[j.index()].contains(&AgentId::new(i)));
            }
        }
        assert_eq!(nb[0].len(), 4);
    }
}
