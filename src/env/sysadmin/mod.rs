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

mod basis;
mod params;
mod policy;
mod topology;

use rand::Rng;

use crate::error::{Error, Result};
use crate::mdp::{
    AgentId, FactoredMdp, FactoredMdpBuilder, LocalView, Simulator, StateVar, StepStatus,
};

pub use basis::{SysAdminBasis, sysadmin_basis, sysadmin_basis_coded, sysadmin_state_basis};
use params::{DEAD, FAULTY, GOOD, SUCCESS};
pub use params::{Load, NOOP, REBOOT, Status, SysAdminParams};
pub use policy::SysAdminPolicy;
pub use topology::{MAX_MACHINES, Topology};

/// Largest status CPT [`SysAdmin::to_factored_mdp`] builds (entries); 3^(k+1)·2·3 for k parents.
const MAX_CPT_ENTRIES: usize = 1 << 24;

/// A validated SysAdmin instance: a topology and its parameters. It is a fast [`Simulator`]
/// and converts to the equivalent [`FactoredMdp`].
///
/// # Examples
/// ```
/// use coordinated_rl::env::sysadmin::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};
/// use coordinated_rl::mdp::{Policy, Simulator};
/// use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};
/// let env = SysAdmin::new(Topology::Star { n: 4 }, SysAdminParams::default())?;
/// let mut rng = Xoshiro256PlusPlus::seed_from_u64(42);
/// let mut x = env.reset(&mut rng);
/// let (mut next, mut r, mut a) = (x.clone(), vec![0.0; 4], vec![0; 4]);
/// let mut total = 0.0;
/// for _ in 0..100 {
///     SysAdminPolicy::RebootWhenDead.act(&x, &mut a, &mut rng)?;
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
    /// [`Error::InvalidConfig`] from [`Topology::parent_sets`] or
    /// [`SysAdminParams::validate`]; [`Error::ResourceLimit`] for more than [`MAX_MACHINES`]
    /// machines.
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
    /// [`Error::InvalidConfig`] when a machine has so many parents that its status CPT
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
                return Err(Error::InvalidConfig {
                    field: format!("parents[{i}]"),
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

/// The typed error of machine `i` holding status `s`, load `l` and action `a`, one of them
/// out of range (kept off the step's hot loop).
#[cold]
fn machine_error(i: usize, s: usize, l: usize, a: usize) -> Error {
    if s > DEAD {
        crate::error::out_of_domain("state", 2 * i, s, DEAD + 1)
    } else if l > SUCCESS {
        crate::error::out_of_domain("state", 2 * i + 1, l, SUCCESS + 1)
    } else {
        crate::error::out_of_domain("joint action", i, a, REBOOT + 1)
    }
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

    fn discount(&self) -> f64 {
        self.params.discount
    }

    fn state_heap_bytes(&self) -> usize {
        // (status, load) per machine.
        self.num_machines()
            .saturating_mul(2 * std::mem::size_of::<usize>())
    }

    fn reset(&self, _rng: &mut dyn Rng) -> Vec<usize> {
        self.initial_state()
    }

    fn step_into(
        &self,
        state: &Vec<usize>,
        joint_action: &[usize],
        next_state: &mut Vec<usize>,
        rewards: &mut [f64],
        rng: &mut dyn Rng,
    ) -> Result<StepStatus> {
        let n = self.num_machines();
        if state.len() != 2 * n || joint_action.len() != n || rewards.len() != n {
            return Err(Error::ShapeMismatch {
                what: format!(
                    "SysAdmin with {n} machines: length of the state, actions, reward slots"
                ),
                expected: format!("{}, {n}, {n}", 2 * n),
                got: format!("{}, {}, {}", state.len(), joint_action.len(), rewards.len()),
            });
        }
        next_state.resize(2 * n, 0);
        let p = &self.params;
        // The RNG comes in as `&mut dyn Rng`: draw the uniforms of a batch of machines with one
        // (virtual) `fill_bytes` call instead of two `next_u64` calls per machine. For the
        // word-based generators (Xoshiro) the bytes are the same little-endian words, in the
        // same order, as successive `next_u64` calls: the streams are unchanged.
        const BATCH: usize = 32;
        let mut words = [0u8; 16 * BATCH];
        for start in (0..n).step_by(BATCH) {
            let end = (start + BATCH).min(n);
            let bytes = &mut words[..16 * (end - start)];
            rng.fill_bytes(bytes);
            for (j, i) in (start..end).enumerate() {
                let (s, l, a) = (state[2 * i], state[2 * i + 1], joint_action[i]);
                if s > DEAD || l > SUCCESS || a > REBOOT {
                    return Err(machine_error(i, s, l, a));
                }
                rewards[i] = if l == SUCCESS { p.success_reward } else { 0.0 };
                // Two uniforms per machine whatever happens, and the outcome computed without
                // data-dependent branches: the random comparisons are unpredictable, and a
                // mispredicted branch costs more than a draw.
                let word = |k: usize| {
                    let mut b = [0u8; 8];
                    b.copy_from_slice(&bytes[8 * k..8 * k + 8]);
                    u64::from_le_bytes(b) >> 11
                };
                let u_status = word(2 * j);
                let u_load = word(2 * j + 1);
                let noop = (a == NOOP) as usize;
                let p_status = self.status_advance_threshold(&self.machines[i], s, state);
                // Good -> Faulty and Faulty -> Dead both advance the status by one; Dead (whose
                // advance probability is 0) stays.
                next_state[2 * i] = noop * (s + (u_status < p_status) as usize);
                // Idle -> Loaded and Loaded -> Success advance the load by one; Success, a dead
                // machine and a reboot give Idle.
                let p_load = self.load_advance[3 * l + s];
                let keep = noop * (s != DEAD && l != SUCCESS) as usize;
                next_state[2 * i + 1] = keep * (l + (u_load < p_load) as usize);
            }
        }
        Ok(StepStatus::default())
    }
}

/// Machine i's local state is s_i = 3·S_i + L_i (9 values); its neighbours are those of the
/// undirected network, [`SysAdmin::neighbourhood`]. The same view as the generic
/// [`FactoredLocalView`](crate::mdp::FactoredLocalView) of [`SysAdmin::to_factored_mdp`].
impl LocalView<Vec<usize>> for SysAdmin {
    fn local_state_count(&self, _agent: AgentId) -> usize {
        9
    }

    fn local_state(&self, state: &Vec<usize>, agent: AgentId) -> Option<usize> {
        if state.len() != 2 * self.num_machines() {
            return None;
        }
        let i = agent.index();
        match (state.get(2 * i), state.get(2 * i + 1)) {
            (Some(&s), Some(&l)) if s < 3 && l < 3 => Some(3 * s + l),
            _ => None,
        }
    }

    fn neighbours(&self) -> Vec<Vec<AgentId>> {
        self.neighbourhood()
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
            matches!(bad.validate(), Err(Error::InvalidConfig { field, .. }) if field == "p_dead_bonus")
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
