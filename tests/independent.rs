//! Independent linear Q-learning (`learn::independent`): the uncoordinated baseline with the
//! same features. Checked on a model this test builds (exactly scored), on a continuous
//! simulator of its own where coordination matters, and against the basis restriction.

mod common;

use common::ModelReference;
use common::models::pumps;
use coordinated_rl::basis::tiles::{TileCoding, TileGroup, Tiled};
use coordinated_rl::basis::{Basis, BasisKind, BlockKind, IndicatorCoding, local_basis_coded};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::eval::{EvalConfig, evaluate_with_seed, stream_rng};
use coordinated_rl::learn::independent::independent_q_learning;
use coordinated_rl::learn::qlearning::{QCredit, QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::{AgentId, Simulator, StepStatus};
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};
use coordinated_rl::rand::{Rng, RngExt};
use coordinated_rl::{Error, Result};

/// "Channels": n radios on a line share a medium. Radio i holds a backlog b_i ∈ [0, 1]; it
/// waits (0) or transmits (1). A radio that transmits while neither neighbour does clears
/// min(b_i, 0.5); two neighbours transmitting together collide and clear nothing, and each
/// pays 0.1. Arrivals are uniform on [0, 0.25]. Radio i's reward is −b_i after the step.
/// Coupled through actions only: whether a transmission pays depends on the neighbours' choices.
struct Channels {
    counts: Vec<usize>,
}

impl Simulator for Channels {
    type State = Vec<f64>;
    fn num_agents(&self) -> usize {
        self.counts.len()
    }
    fn action_counts(&self) -> &[usize] {
        &self.counts
    }
    fn discount(&self) -> f64 {
        0.9
    }
    fn reset(&self, rng: &mut dyn Rng) -> Vec<f64> {
        (0..self.counts.len())
            .map(|_| rng.random::<f64>() * 0.5)
            .collect()
    }
    fn step_into(
        &self,
        state: &Vec<f64>,
        a: &[usize],
        next: &mut Vec<f64>,
        rewards: &mut [f64],
        rng: &mut dyn Rng,
    ) -> Result<StepStatus> {
        let n = self.counts.len();
        next.resize(n, 0.0);
        for i in 0..n {
            let busy = (i > 0 && a[i - 1] == 1) || (i + 1 < n && a[i + 1] == 1);
            let sent = if a[i] == 1 && !busy {
                state[i].min(0.5)
            } else {
                0.0
            };
            let collide = if a[i] == 1 && busy { 0.1 } else { 0.0 };
            let arrival = rng.random::<f64>() * 0.25;
            next[i] = (state[i] - sent + arrival).clamp(0.0, 1.0);
            rewards[i] = -next[i] - collide;
        }
        Ok(StepStatus::default())
    }
}

type TiledChannels = Tiled<Channels, fn(&Vec<f64>, usize) -> f64>;

/// The channels seen through tiles of each backlog (8 tiles, 4 tilings) and of each pair of
/// neighbours' backlogs (4 × 4 tiles, 2 tilings), with the coordinated basis over them: a
/// constant, each radio's tiles over its action, each pair's over both actions.
fn channels(n: usize) -> (TiledChannels, Basis) {
    let single = (0..n).map(|i| TileGroup {
        dims: vec![i],
        low: vec![0.0],
        high: vec![1.0],
        tiles: 8,
        tilings: 4,
    });
    let pairs = (0..n - 1).map(|i| TileGroup {
        dims: vec![i, i + 1],
        low: vec![0.0; 2],
        high: vec![1.0; 2],
        tiles: 4,
        tilings: 2,
    });
    let coding = TileCoding::new(n, single.chain(pairs).collect()).unwrap();
    let mut basis = Basis::new(coding.cards().to_vec(), vec![2; n]).unwrap();
    basis.add_constant("constant", AgentId::new(0)).unwrap();
    for i in 0..n {
        let a = AgentId::new(i);
        coding.add_blocks(&mut basis, i, a, &[a]).unwrap();
        if i + 1 < n {
            coding
                .add_blocks(&mut basis, n + i, a, &[a, AgentId::new(i + 1)])
                .unwrap();
        }
    }
    #[allow(clippy::ptr_arg)] // the simulator's state type is `Vec<f64>`
    fn level(s: &Vec<f64>, d: usize) -> f64 {
        s[d]
    }
    let env = Tiled::new(
        Channels { counts: vec![2; n] },
        coding,
        level as fn(&Vec<f64>, usize) -> f64,
    );
    (env, basis)
}

/// Values per agent (20 runs of 100 steps, evaluation seed 7) of coordinated and independent
/// Q-learning with their defaults on the same features, training seed `seed`.
fn both(env: &TiledChannels, basis: &Basis, seed: u64) -> (f64, f64) {
    let e = EvalConfig::default();
    let mut qc = LinearQFunction::new(basis.clone(), &PlanOptions::default()).unwrap();
    let config = QLearningConfig::default();
    coordinated_q_learning(env, &mut qc, &config, &mut stream_rng(seed, 1)).unwrap();
    let mut qi =
        LinearQFunction::new(basis.own_actions().unwrap(), &PlanOptions::default()).unwrap();
    independent_q_learning(env, &mut qi, &config, &mut stream_rng(seed, 1)).unwrap();
    let vc = evaluate_with_seed(env, &GreedyPolicy::new(&qc), &e, 7)
        .unwrap()
        .mean;
    let vi = evaluate_with_seed(env, &GreedyPolicy::new(&qi), &e, 7)
        .unwrap()
        .mean;
    (vc, vi)
}

#[test]
fn coordination_beats_independence_where_actions_collide() {
    // Measured (n = 4, 6; 4 seeds): coordinated −1.89…−1.92, independent −3.43…−4.27,
    // uniform random −6.07 / −6.55.
    let n = 4;
    let (env, basis) = channels(n);
    let random = coordinated_rl::mdp::UniformRandomPolicy::new(vec![2; n]).unwrap();
    let v_random = evaluate_with_seed(&env, &random, &EvalConfig::default(), 7)
        .unwrap()
        .mean;
    let runs: Vec<(f64, f64)> = (0..3).map(|s| both(&env, &basis, s)).collect();
    println!("channels n = {n}: (coordinated, independent) {runs:?}, random {v_random:.3}");
    let worst_coordinated = runs.iter().map(|r| r.0).fold(f64::INFINITY, f64::min);
    let best_independent = runs.iter().map(|r| r.1).fold(f64::NEG_INFINITY, f64::max);
    assert!(
        worst_coordinated > best_independent + 0.5,
        "coordinated {worst_coordinated} vs independent {best_independent}"
    );
    // Independent learners still learn something: better than acting at random.
    assert!(
        best_independent > v_random + 1.0,
        "{best_independent} vs {v_random}"
    );
}

#[test]
fn independent_learning_suffices_without_action_coupling() {
    // The pumps are coupled through states only (an upstream tank's level), never through
    // actions: each agent's best action depends on what it can see, so independent learners
    // reach the optimum's neighbourhood too (exact values). The single basis's
    // backprojections read each agent's own pump only, so it is its own restriction.
    for n in [3, 4] {
        let mdp = pumps(n);
        let r = ModelReference::new(&mdp);
        let single = local_basis_coded(&mdp, BasisKind::Single, IndicatorCoding::OneHot).unwrap();
        let basis = single.own_actions().unwrap();
        assert_eq!(basis.num_features(), single.num_features());
        let mut q = LinearQFunction::new(basis, &PlanOptions::default()).unwrap();
        independent_q_learning(
            &mdp,
            &mut q,
            &QLearningConfig::default(),
            &mut stream_rng(3, 1),
        )
        .unwrap();
        let share = r.share(r.value(&GreedyPolicy::new(&q)));
        println!("pumps {n}: independent q = {share:.3}");
        assert!(share > 0.9, "pumps {n}: q = {share}");
    }
}

#[test]
fn own_actions_keeps_the_state_features() {
    let (_, pair) = channels(4);
    let own = pair.own_actions().unwrap();
    assert_eq!(own.blocks().len(), pair.blocks().len());
    let mut restricted = 0;
    for (b, o) in pair.blocks().iter().zip(own.blocks()) {
        assert_eq!(
            (b.name(), b.owner(), b.state_scope()),
            (o.name(), o.owner(), o.state_scope())
        );
        if b.agent_scope().is_empty() {
            assert!(o.agent_scope().is_empty());
        } else {
            assert_eq!(o.agent_scope(), &[b.owner()]);
        }
        if b.agent_scope().len() > 1 {
            restricted += 1;
            assert_eq!(o.num_features() * b.action_entries(), b.num_features() * 2);
            assert!(matches!(o.kind(), BlockKind::Indicator));
        } else {
            assert_eq!(o.num_features(), b.num_features());
        }
    }
    assert!(restricted > 0, "the pair basis has blocks over two agents");
    // The restriction has no factor over two agents: the greedy joint action is each agent's
    // own argmax of its blocks, here checked against a direct per-agent maximisation.
    let mut q = LinearQFunction::new(own.clone(), &PlanOptions::default()).unwrap();
    let w: Vec<f64> = (0..q.num_features())
        .map(|k| ((k * 7919) % 101) as f64 / 101.0)
        .collect();
    q.set_weights(&w).unwrap();
    let state: Vec<usize> = own
        .state_cards()
        .iter()
        .map(|c| (c * 5 / 7).min(c - 1))
        .collect();
    let mut ws = q.workspace();
    q.greedy(&mut ws, &state).unwrap();
    let greedy = ws.action().to_vec();
    for i in 0..greedy.len() {
        let mut best = (f64::NEG_INFINITY, 0);
        for ai in 0..2 {
            let mut a = greedy.clone();
            a[i] = ai;
            let v = q.value(&state, &a).unwrap();
            if v > best.0 {
                best = (v, ai);
            }
        }
        assert_eq!(greedy[i], best.1, "agent {i}");
    }
}

#[test]
fn refusals_are_typed() {
    let mdp = pumps(3);
    let pair = local_basis_coded(&mdp, BasisKind::Pair, IndicatorCoding::OneHot).unwrap();
    let single = local_basis_coded(&mdp, BasisKind::Single, IndicatorCoding::OneHot).unwrap();
    // A basis that reads a neighbour's action.
    let mut q = LinearQFunction::new(pair.clone(), &PlanOptions::default()).unwrap();
    let two = pair
        .blocks()
        .iter()
        .find(|b| b.agent_scope().len() > 1)
        .unwrap();
    match independent_q_learning(
        &mdp,
        &mut q,
        &QLearningConfig::default(),
        &mut stream_rng(0, 0),
    ) {
        Err(Error::InvalidBlock { block, reason }) => {
            assert_eq!(block, two.name());
            assert!(reason.contains("own_actions"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    // The team error.
    let mut q = LinearQFunction::new(single, &PlanOptions::default()).unwrap();
    let team = QLearningConfig::default().with_credit(QCredit::Team);
    match independent_q_learning(&mdp, &mut q, &team, &mut stream_rng(0, 0)) {
        Err(Error::InvalidConfig { field, .. }) => assert_eq!(field, "QLearningConfig.credit"),
        other => panic!("{other:?}"),
    }
    // A tables block over two agents cannot be restricted (the pair basis's backprojections).
    match pair.own_actions() {
        Err(Error::InvalidBlock { block, .. }) => assert_eq!(block, two.name()),
        other => panic!("{other:?}"),
    }
    let mut tables = Basis::for_mdp(&mdp);
    tables
        .add_tables(
            "joint cost",
            AgentId::new(0),
            vec![],
            vec![AgentId::new(0), AgentId::new(1)],
            1,
            vec![0.0, 1.0, 1.0, 2.0],
        )
        .unwrap();
    match tables.own_actions() {
        Err(Error::InvalidBlock { block, .. }) => assert_eq!(block, "joint cost"),
        other => panic!("{other:?}"),
    }
}
