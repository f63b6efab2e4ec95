//! A factored MDP of your own, end to end: the model is the only thing written here. Every
//! other piece — bases, LSPI, coordinated Q-learning, policy gradient, the factored LP, the
//! DR/DVF baselines, exact evaluation — comes from the library's generic layers.
//!
//! The model: a line of `n` firefighters between `n + 1` houses (after the fire-fighting
//! problems of Oliehoek et al., 2008, simplified: any fighting agent lowers a burning house's
//! level w.p. 0.7). House levels are 0..=2, every level starts uniform, and agent i owns the
//! reward −level of house i (the last agent also house n).
//!
//! ```sh
//! cargo run --release --example custom_mdp -- --n 3 --json
//! ```
//! prints one line per method (or one JSON object): the exact expected discounted value per
//! agent of the learned greedy policy from the initial distribution, next to the optimum and
//! the uniform random policy. `--n` up to 5 keeps the exact solver fast. Errors print one
//! `error: …` line (exit status 2 for bad flags, 1 for an internal failure); a closed stdout
//! ends the run quietly.

#[path = "shared/cli.rs"]
mod cli;

use std::process::ExitCode;

use clap::Parser;
use coordinated_rl::basis::{BasisKind, IndicatorCoding, local_basis, local_basis_coded};
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::eval::{collect_protocol_samples, stream_rng};
use coordinated_rl::learn::baselines::{DistributedConfig, DistributedScheme, train_distributed};
use coordinated_rl::learn::lspi::{LspiConfig, lspi};
use coordinated_rl::learn::policy_gradient::{PolicyGradientConfig, policy_gradient};
use coordinated_rl::learn::qlearning::{QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::{
    ExactConfig, ExactSolver, FactoredLocalView, FactoredMdp, FactoredMdpBuilder,
    InitialDistribution, Policy,
};
use coordinated_rl::planning::{FactoredLp, LpConfig, local_state_basis, lp_q_function};
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};
use coordinated_rl::rand::{SeedableRng, rngs::Xoshiro256PlusPlus};

/// Train every learner on a user-built fire-fighting line and compare with the exact optimum.
#[derive(Parser, Debug)]
struct Args {
    /// Number of firefighters (houses: n + 1).
    #[arg(long, default_value_t = 3)]
    n: usize,
    /// Seed of all sampling and learning.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

const GAMMA: f64 = 0.95;

/// The model: the only code a user writes.
fn fire_line(n: usize) -> coordinated_rl::Result<FactoredMdp> {
    let mut b = FactoredMdpBuilder::new(GAMMA);
    let houses: Vec<_> = (0..=n)
        .map(|h| b.add_state_var(format!("house{h}"), 3))
        .collect();
    let agents: Vec<_> = (0..n)
        .map(|i| b.add_agent(format!("firefighter{i}"), 2))
        .collect();
    for h in 0..=n {
        // House h burns more when a neighbour burns; agents h−1 (action 1) and h (action 0)
        // can fight it.
        let sp: Vec<_> = (h.saturating_sub(1)..=(h + 1).min(n))
            .map(|j| houses[j])
            .collect();
        let mine = sp.iter().position(|&v| v == houses[h]).unwrap_or(0);
        let left = h.checked_sub(1).map(|j| agents[j]);
        let right = (h < n).then(|| agents[h]);
        let ap: Vec<_> = left.into_iter().chain(right).collect();
        let (has_left, has_right) = (left.is_some(), right.is_some());
        b.set_transition_fn(houses[h], sp, ap, move |x, a, row| {
            let level = x[mine];
            let neighbour_burns = x.iter().enumerate().any(|(j, &v)| j != mine && v > 0);
            let mut k = 0;
            let mut slot = 0;
            if has_left {
                k += usize::from(a[slot] == 1);
                slot += 1;
            }
            if has_right {
                k += usize::from(a[slot] == 0);
            }
            let up = (level + 1).min(2);
            let down = level.saturating_sub(1);
            match (k, neighbour_burns, level) {
                (0, true, _) => {
                    row[up] += 0.8;
                    row[level] += 0.2;
                }
                (0, false, 0) => row[0] += 1.0,
                (0, false, _) => {
                    row[up] += 0.4;
                    row[level] += 0.6;
                }
                (1, _, _) => {
                    row[down] += 0.7;
                    row[level] += 0.3;
                }
                _ => row[0] += 1.0,
            }
        })?;
        b.add_reward(
            agents[h.min(n - 1)],
            vec![houses[h]],
            vec![],
            vec![0.0, -1.0, -2.0],
        );
    }
    b.set_initial_distribution(InitialDistribution::uniform(&vec![3; n + 1]));
    b.build()
}

/// E[V^π(x₀)] per agent of a deterministic policy, exactly.
fn exact_value(
    solver: &ExactSolver,
    pi: &dyn Policy<Vec<usize>>,
    n: usize,
) -> coordinated_rl::Result<f64> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
    let eval = solver.evaluate_policy(|x, a| pi.act(&x.to_vec(), a, &mut rng))?;
    Ok(solver.initial_value(&eval.values)? / n as f64)
}

fn run(args: &Args) -> Result<Vec<(&'static str, f64)>, cli::Failure> {
    if !(1..=5).contains(&args.n) {
        return Err(cli::Failure::input(format!(
            "--n {} is outside 1..=5 (the exact solver's range here)",
            args.n
        )));
    }
    let n = args.n;
    let mdp = fire_line(n)?;
    let solver = ExactSolver::new(&mdp, ExactConfig::default())?;
    let sol = solver.solve()?;
    let mut rows = vec![("optimal", solver.initial_value(&sol.values)? / n as f64)];
    let k = solver.space().num_joint_actions();
    let random = solver.evaluate_stochastic_policy(|_, p| p.fill(1.0 / k as f64))?;
    rows.push(("random", solver.initial_value(&random.values)? / n as f64));
    let opts = PlanOptions::default();

    // LSPI on the model's own samples (the protocol: 40·n episodes of 15 random steps).
    let corpus = collect_protocol_samples(&mdp, &mut stream_rng(args.seed, 0))?;
    let mut q = LinearQFunction::new(local_basis(&mdp, BasisKind::Pair)?, &opts)?;
    lspi(&mut q, &corpus, &LspiConfig::default())?;
    rows.push(("lspi", exact_value(&solver, &GreedyPolicy::new(&q), n)?));

    // The factored LP, model-based.
    let basis = local_state_basis(&mdp, BasisKind::Pair)?;
    let lp = FactoredLp::new(&mdp, &basis, &LpConfig::default())?.solve()?;
    let q_lp = lp_q_function(&mdp, &basis, &lp.weights, &opts)?;
    rows.push(("lp", exact_value(&solver, &GreedyPolicy::new(q_lp), n)?));

    // Online learners in the model's simulator.
    // Gradient learners want one-hot indicators (see `IndicatorCoding`).
    let one_hot = local_basis_coded(&mdp, BasisKind::Single, IndicatorCoding::OneHot)?;
    let mut q = LinearQFunction::new(one_hot, &opts)?;
    coordinated_q_learning(
        &mdp,
        &mut q,
        &QLearningConfig::default(),
        &mut stream_rng(args.seed, 1),
    )?;
    rows.push((
        "qlearning",
        exact_value(&solver, &GreedyPolicy::new(&q), n)?,
    ));
    let mut q = LinearQFunction::new(local_basis(&mdp, BasisKind::Single)?, &opts)?;
    policy_gradient(
        &mdp,
        &mut q,
        &PolicyGradientConfig::default(),
        &mut stream_rng(args.seed, 2),
    )?;
    rows.push((
        "policy-gradient",
        exact_value(&solver, &GreedyPolicy::new(&q), n)?,
    ));
    let view = FactoredLocalView::new(&mdp)?;
    for (name, scheme) in [
        ("dr", DistributedScheme::Reward),
        ("dvf", DistributedScheme::ValueFunction),
    ] {
        let rep = train_distributed(
            &mdp,
            &view,
            scheme,
            &DistributedConfig::default(),
            &mut stream_rng(args.seed, 3),
        )?;
        rows.push((name, exact_value(&solver, &rep.policy, n)?));
    }
    Ok(rows)
}

fn main() -> ExitCode {
    cli::main_with(|| {
        let args: Args = cli::parse_args();
        let rows = run(&args)?;
        let mut out = cli::stdout();
        if args.json {
            let obj: serde_json::Map<String, serde_json::Value> = rows
                .iter()
                .map(|(k, v)| (k.to_string(), serde_json::json!(v)))
                .chain([
                    ("n".to_string(), serde_json::json!(args.n)),
                    ("seed".to_string(), serde_json::json!(args.seed)),
                    ("discount".to_string(), serde_json::json!(GAMMA)),
                ])
                .collect();
            writeln!(out, "{}", serde_json::Value::Object(obj));
        } else {
            writeln!(
                out,
                "fire-fighting line, n = {}: exact discounted value per agent from the initial distribution",
                args.n
            );
            for (k, v) in rows {
                writeln!(out, "{k:>16} {v:9.4}");
            }
        }
        Ok(())
    })
}
