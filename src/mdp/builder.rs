//! The builder (and serialised form) of factored MDPs.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::mdp::cpt::{Cpt, checked_product, for_each_assignment, strides_of};
use crate::mdp::ids::{AgentId, StateVar};
use crate::mdp::initial::InitialDistribution;
use crate::mdp::model::{CPT_ROW_SUM_TOLERANCE, FactoredMdp};
use crate::mdp::reward::LocalReward;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(in crate::mdp) struct NamedDomain {
    pub(in crate::mdp) name: String,
    pub(in crate::mdp) card: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(in crate::mdp) struct CptSpec {
    pub(in crate::mdp) var: StateVar,
    pub(in crate::mdp) state_parents: Vec<StateVar>,
    pub(in crate::mdp) agent_parents: Vec<AgentId>,
    pub(in crate::mdp) probs: Vec<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(in crate::mdp) struct RewardSpec {
    pub(in crate::mdp) agent: AgentId,
    pub(in crate::mdp) state_scope: Vec<StateVar>,
    pub(in crate::mdp) agent_scope: Vec<AgentId>,
    pub(in crate::mdp) values: Vec<f64>,
}

/// Most entries [`FactoredMdpBuilder::set_transition_fn`] tabulates for one CPT (2^26).
pub const MAX_CPT_ENTRIES: usize = 1 << 26;

/// Builds a [`FactoredMdp`]; every check happens in [`FactoredMdpBuilder::build`].
///
/// It is also the serialised form of a model (serde), so a model written to JSON is re-validated
/// when read back.
///
/// # Examples
/// A one-variable, one-agent model: a lamp that action 1 switches on, and that stays as it is
/// under action 0; reward 1 while it is on.
/// ```
/// use coordinated_rl::mdp::FactoredMdpBuilder;
/// let mut b = FactoredMdpBuilder::new(0.9);
/// let lamp = b.add_state_var("lamp", 2);
/// let me = b.add_agent("me", 2);
/// // Rows over (lamp, me): (off,0) (off,1) (on,0) (on,1).
/// b.set_transition(lamp, vec![lamp], vec![me], vec![1., 0., 0., 1., 0., 1., 0., 1.]);
/// b.add_reward(me, vec![lamp], vec![], vec![0., 1.]);
/// b.set_initial_state(vec![0]);
/// let mdp = b.build()?;
/// assert_eq!(mdp.num_state_vars(), 1);
/// # Ok::<(), coordinated_rl::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FactoredMdpBuilder {
    pub(in crate::mdp) discount: f64,
    pub(in crate::mdp) state_vars: Vec<NamedDomain>,
    pub(in crate::mdp) agents: Vec<NamedDomain>,
    pub(in crate::mdp) transitions: Vec<CptSpec>,
    pub(in crate::mdp) rewards: Vec<RewardSpec>,
    pub(in crate::mdp) initial_state: Option<Vec<usize>>,
    /// An initial distribution (takes the place of `initial_state` when set).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(in crate::mdp) initial_distribution: Option<InitialDistribution>,
    /// Declared owners of state variables (for local scopes); empty when none was declared.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub(in crate::mdp) owners: Vec<(StateVar, AgentId)>,
}

impl FactoredMdpBuilder {
    /// An empty model with discount factor `discount` (checked by `build`: 0 ≤ γ < 1).
    pub fn new(discount: f64) -> Self {
        FactoredMdpBuilder {
            discount,
            state_vars: Vec::new(),
            agents: Vec::new(),
            transitions: Vec::new(),
            rewards: Vec::new(),
            initial_state: None,
            initial_distribution: None,
            owners: Vec::new(),
        }
    }

    /// Declares a state variable with `card` values and returns its index.
    pub fn add_state_var(&mut self, name: impl Into<String>, card: usize) -> StateVar {
        self.state_vars.push(NamedDomain {
            name: name.into(),
            card,
        });
        StateVar(self.state_vars.len() - 1)
    }

    /// Declares an agent with `num_actions` actions and returns its index.
    pub fn add_agent(&mut self, name: impl Into<String>, num_actions: usize) -> AgentId {
        self.agents.push(NamedDomain {
            name: name.into(),
            card: num_actions,
        });
        AgentId(self.agents.len() - 1)
    }

    /// Sets the CPT of next-state variable `var` over the given parents; `probs` is row-major
    /// over (state parents, agent parents), each row holding `card(var)` probabilities.
    pub fn set_transition(
        &mut self,
        var: StateVar,
        state_parents: Vec<StateVar>,
        agent_parents: Vec<AgentId>,
        probs: Vec<f64>,
    ) -> &mut Self {
        self.transitions.push(CptSpec {
            var,
            state_parents,
            agent_parents,
            probs,
        });
        self
    }

    /// Sets the CPT of `var` by calling `f(state_parent_values, agent_parent_values, row)` for
    /// every parent assignment; `f` writes the row (initially zero).
    ///
    /// # Errors
    /// [`Error::UnknownModelIndex`] when `var` or a parent has not been declared yet, or
    /// [`Error::InvalidCpt`] when the table size overflows, [`Error::ResourceLimit`] above
    /// [`MAX_CPT_ENTRIES`] entries, [`Error::InvalidModel`] when `var` has no values.
    pub fn set_transition_fn(
        &mut self,
        var: StateVar,
        state_parents: Vec<StateVar>,
        agent_parents: Vec<AgentId>,
        mut f: impl FnMut(&[usize], &[usize], &mut [f64]),
    ) -> Result<&mut Self> {
        let context = || format!("transition of state variable {}", var.0);
        let card = self.state_card(var, &context)?;
        let cards = self.parent_cards(&state_parents, &agent_parents, &context)?;
        let rows = checked_product(&cards, || Error::InvalidCpt {
            var: var.0,
            reason: "table size overflows".into(),
        })?;
        let size = rows.checked_mul(card).ok_or_else(|| Error::InvalidCpt {
            var: var.0,
            reason: "table size overflows".into(),
        })?;
        if card == 0 {
            return Err(Error::InvalidModel {
                reason: format!("state variable {} has no values", var.0),
            });
        }
        if size > MAX_CPT_ENTRIES {
            return Err(Error::ResourceLimit {
                what: format!("transition table of state variable {} (entries)", var.0),
                needed: size as u128,
                cap: MAX_CPT_ENTRIES as u128,
            });
        }
        let ns = state_parents.len();
        let mut probs = vec![0.0; size];
        let mut chunks = probs.chunks_exact_mut(card);
        for_each_assignment(&cards, |a| {
            if let Some(row) = chunks.next() {
                f(&a[..ns], &a[ns..], row);
            }
        });
        Ok(self.set_transition(var, state_parents, agent_parents, probs))
    }

    /// Adds a local reward owned by `agent`; `values` is row-major over (state scope, agent
    /// scope).
    pub fn add_reward(
        &mut self,
        agent: AgentId,
        state_scope: Vec<StateVar>,
        agent_scope: Vec<AgentId>,
        values: Vec<f64>,
    ) -> &mut Self {
        self.rewards.push(RewardSpec {
            agent,
            state_scope,
            agent_scope,
            values,
        });
        self
    }

    /// Adds a local reward owned by `agent` by calling `f(state_values, agent_actions)` for
    /// every assignment of (state scope, agent scope), in the row-major order of
    /// [`add_reward`](Self::add_reward).
    ///
    /// # Errors
    /// [`Error::UnknownModelIndex`] when `agent` or a scope member has not been declared yet;
    /// [`Error::InvalidReward`] when the table size overflows; [`Error::ResourceLimit`] above
    /// [`MAX_CPT_ENTRIES`] entries. Non-finite values are refused by `build`.
    ///
    /// # Examples
    /// ```
    /// use coordinated_rl::mdp::FactoredMdpBuilder;
    /// let mut b = FactoredMdpBuilder::new(0.9);
    /// let x = b.add_state_var("stock", 4);
    /// let a = b.add_agent("shop", 3);
    /// b.set_transition_fn(x, vec![x], vec![], |s, _, row| row[s[0]] = 1.0)?;
    /// // Holding cost 0.1 per unit, 0.2 per unit ordered.
    /// b.add_reward_fn(a, vec![x], vec![a], |s, q| -0.1 * s[0] as f64 - 0.2 * q[0] as f64)?;
    /// let mdp = b.build()?;
    /// assert!((mdp.reward(&[3], &[2])? + 0.7).abs() < 1e-12);
    /// # Ok::<(), coordinated_rl::Error>(())
    /// ```
    pub fn add_reward_fn(
        &mut self,
        agent: AgentId,
        state_scope: Vec<StateVar>,
        agent_scope: Vec<AgentId>,
        mut f: impl FnMut(&[usize], &[usize]) -> f64,
    ) -> Result<&mut Self> {
        let index = self.rewards.len();
        let context = || format!("reward {index}");
        self.agent_card(agent, &context)?;
        let cards = self.parent_cards(&state_scope, &agent_scope, &context)?;
        let size = checked_product(&cards, || Error::InvalidReward {
            index,
            reason: "table size overflows".into(),
        })?;
        if size > MAX_CPT_ENTRIES {
            return Err(Error::ResourceLimit {
                what: format!("reward table {index} (entries)"),
                needed: size as u128,
                cap: MAX_CPT_ENTRIES as u128,
            });
        }
        let ns = state_scope.len();
        let mut values = Vec::with_capacity(size);
        for_each_assignment(&cards, |a| values.push(f(&a[..ns], &a[ns..])));
        Ok(self.add_reward(agent, state_scope, agent_scope, values))
    }

    /// Sets a fixed initial state (one value per state variable). Without this or
    /// [`FactoredMdpBuilder::set_initial_distribution`], episodes start in the all-zeros state.
    pub fn set_initial_state(&mut self, state: Vec<usize>) -> &mut Self {
        self.initial_state = Some(state);
        self.initial_distribution = None;
        self
    }

    /// Sets the initial-state distribution (replacing a fixed initial state).
    pub fn set_initial_distribution(&mut self, distribution: InitialDistribution) -> &mut Self {
        match distribution {
            InitialDistribution::Fixed(s) => {
                self.initial_state = Some(s);
                self.initial_distribution = None;
            }
            d => {
                self.initial_state = None;
                self.initial_distribution = Some(d);
            }
        }
        self
    }

    /// Declares that state variable `var` belongs to `agent`'s local state (see
    /// [`FactoredMdp::local_state_vars`]). A variable may be declared for several agents.
    pub fn set_owner(&mut self, var: StateVar, agent: AgentId) -> &mut Self {
        self.owners.push((var, agent));
        self
    }

    fn state_card(&self, var: StateVar, context: &impl Fn() -> String) -> Result<usize> {
        self.state_vars
            .get(var.0)
            .map(|d| d.card)
            .ok_or_else(|| Error::UnknownModelIndex {
                context: context(),
                kind: "state variable",
                index: var.0,
                count: self.state_vars.len(),
            })
    }

    fn agent_card(&self, agent: AgentId, context: &impl Fn() -> String) -> Result<usize> {
        self.agents
            .get(agent.0)
            .map(|d| d.card)
            .ok_or_else(|| Error::UnknownModelIndex {
                context: context(),
                kind: "agent",
                index: agent.0,
                count: self.agents.len(),
            })
    }

    fn parent_cards(
        &self,
        state_parents: &[StateVar],
        agent_parents: &[AgentId],
        context: &impl Fn() -> String,
    ) -> Result<Vec<usize>> {
        let mut cards = Vec::with_capacity(state_parents.len() + agent_parents.len());
        for &p in state_parents {
            cards.push(self.state_card(p, context)?);
        }
        for &a in agent_parents {
            cards.push(self.agent_card(a, context)?);
        }
        Ok(cards)
    }

    /// Validates everything and builds the model.
    ///
    /// # Errors
    /// - [`Error::InvalidConfig`]: discount outside [0, 1).
    /// - [`Error::InvalidModel`]: no state variable or agent, a zero cardinality, a state
    ///   variable without a CPT or with two, a wrong initial state.
    /// - [`Error::UnknownModelIndex`]: a CPT or reward naming an undeclared variable or agent.
    /// - [`Error::InvalidCpt`]: repeated parents, or a table length that does not match.
    /// - [`Error::InvalidCptRow`]: a row with a negative or NaN entry, or not summing to 1.
    /// - [`Error::InvalidReward`]: a repeated scope variable, wrong length, non-finite entry.
    pub fn build(&self) -> Result<FactoredMdp> {
        if !(0.0..1.0).contains(&self.discount) {
            return Err(Error::InvalidConfig {
                field: "FactoredMdpBuilder.discount".into(),
                value: self.discount.to_string(),
                reason: "must lie in [0, 1)".into(),
            });
        }
        if self.state_vars.is_empty() || self.agents.is_empty() {
            return Err(Error::InvalidModel {
                reason: "a model needs at least one state variable and one agent".into(),
            });
        }
        for (i, d) in self.state_vars.iter().enumerate() {
            if d.card == 0 {
                return Err(Error::InvalidModel {
                    reason: format!("state variable {i} ({}) has no values", d.name),
                });
            }
        }
        for (i, d) in self.agents.iter().enumerate() {
            if d.card == 0 {
                return Err(Error::InvalidModel {
                    reason: format!("agent {i} ({}) has no actions", d.name),
                });
            }
        }
        let mut slots: Vec<Option<Cpt>> = vec![None; self.state_vars.len()];
        for spec in &self.transitions {
            let cpt = self.build_cpt(spec)?;
            let slot = &mut slots[spec.var.0];
            if slot.is_some() {
                return Err(Error::InvalidModel {
                    reason: format!("state variable {} has two transition tables", spec.var.0),
                });
            }
            *slot = Some(cpt);
        }
        let mut transitions = Vec::with_capacity(slots.len());
        for (i, slot) in slots.into_iter().enumerate() {
            transitions.push(slot.ok_or_else(|| Error::InvalidModel {
                reason: format!("state variable {i} has no transition table"),
            })?);
        }
        let rewards = self
            .rewards
            .iter()
            .enumerate()
            .map(|(k, r)| self.build_reward(k, r))
            .collect::<Result<Vec<_>>>()?;
        let initial = match (&self.initial_distribution, &self.initial_state) {
            (Some(d), _) => d.clone(),
            (None, Some(s)) => InitialDistribution::Fixed(s.clone()),
            (None, None) => InitialDistribution::Fixed(vec![0; self.state_vars.len()]),
        };
        let state_cards: Vec<usize> = self.state_vars.iter().map(|d| d.card).collect();
        let action_counts: Vec<usize> = self.agents.iter().map(|d| d.card).collect();
        initial.validate(&state_cards)?;
        let local_scopes = self.local_scopes(&transitions)?;
        Ok(FactoredMdp {
            spec: self.clone(),
            state_cards,
            action_counts,
            transitions,
            rewards,
            initial,
            local_scopes,
        })
    }

    /// Each agent's local state variables: the declared ones, and for every variable without a
    /// declared owner, the agents among the action parents of its CPT.
    fn local_scopes(&self, transitions: &[Cpt]) -> Result<Vec<Vec<StateVar>>> {
        let mut scopes: Vec<Vec<StateVar>> = vec![Vec::new(); self.agents.len()];
        let mut declared = vec![false; self.state_vars.len()];
        for &(v, a) in &self.owners {
            let context = || format!("owner of state variable {}", v.0);
            self.state_card(v, &context)?;
            self.agent_card(a, &context)?;
            declared[v.0] = true;
            scopes[a.0].push(v);
        }
        for cpt in transitions {
            if !declared[cpt.var().0] {
                for a in cpt.agent_parents() {
                    scopes[a.0].push(cpt.var());
                }
            }
        }
        for s in &mut scopes {
            s.sort_unstable();
            s.dedup();
        }
        Ok(scopes)
    }

    fn build_cpt(&self, spec: &CptSpec) -> Result<Cpt> {
        let var = spec.var.0;
        let context = || format!("transition of state variable {var}");
        let card = self.state_card(spec.var, &context)?;
        let parent_cards = self.parent_cards(&spec.state_parents, &spec.agent_parents, &context)?;
        if has_duplicate(&spec.state_parents) || has_duplicate(&spec.agent_parents) {
            return Err(Error::InvalidCpt {
                var,
                reason: "a parent is listed twice".into(),
            });
        }
        let overflow = || Error::InvalidCpt {
            var,
            reason: "table size overflows".into(),
        };
        let rows = checked_product(&parent_cards, overflow)?;
        let expected = rows.checked_mul(card).ok_or_else(overflow)?;
        if spec.probs.len() != expected {
            return Err(Error::InvalidCpt {
                var,
                reason: format!(
                    "table has {} entries, but {rows} parent assignments x {card} values need {expected}",
                    spec.probs.len()
                ),
            });
        }
        for (row, r) in spec.probs.chunks_exact(card).enumerate() {
            if let Some((v, p)) = r.iter().enumerate().find(|(_, p)| p.is_nan() || **p < 0.0) {
                return Err(Error::InvalidCptRow {
                    var,
                    row,
                    reason: format!("probability of value {v} is {p}"),
                });
            }
            let sum: f64 = r.iter().sum();
            if sum.is_nan() || (sum - 1.0).abs() > CPT_ROW_SUM_TOLERANCE {
                return Err(Error::InvalidCptRow {
                    var,
                    row,
                    reason: format!("probabilities sum to {sum}, not 1"),
                });
            }
        }
        Ok(Cpt {
            var: spec.var,
            card,
            state_parents: spec.state_parents.clone(),
            agent_parents: spec.agent_parents.clone(),
            row_strides: strides_of(&parent_cards),
            parent_cards,
            probs: spec.probs.clone(),
        })
    }

    fn build_reward(&self, index: usize, spec: &RewardSpec) -> Result<LocalReward> {
        let context = || format!("local reward {index}");
        self.agent_card(spec.agent, &context)?;
        let cards = self.parent_cards(&spec.state_scope, &spec.agent_scope, &context)?;
        if has_duplicate(&spec.state_scope) || has_duplicate(&spec.agent_scope) {
            return Err(Error::InvalidReward {
                index,
                reason: "a scope variable is listed twice".into(),
            });
        }
        let size = checked_product(&cards, || Error::InvalidReward {
            index,
            reason: "table size overflows".into(),
        })?;
        if spec.values.len() != size {
            return Err(Error::InvalidReward {
                index,
                reason: format!(
                    "table has {} entries, its scope needs {size}",
                    spec.values.len()
                ),
            });
        }
        if let Some((e, v)) = spec.values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(Error::InvalidReward {
                index,
                reason: format!("entry {e} is {v}"),
            });
        }
        Ok(LocalReward {
            agent: spec.agent,
            state_scope: spec.state_scope.clone(),
            agent_scope: spec.agent_scope.clone(),
            strides: strides_of(&cards),
            cards,
            values: spec.values.clone(),
        })
    }
}

fn has_duplicate<T: Ord + Copy>(xs: &[T]) -> bool {
    let mut v = xs.to_vec();
    v.sort_unstable();
    v.windows(2).any(|w| w[0] == w[1])
}
