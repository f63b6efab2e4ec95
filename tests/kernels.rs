//! The scalar kernels give the same bits as the wide ones (AVX2, AVX-512F) that this CPU runs.
//!
//! The kernel set is chosen once per process ([`coordinated_rl::simd`]), so the test runs a
//! fixed workload here and again in a child process of this test binary with
//! `COORDINATED_RL_SCALAR=1`, and compares every result bit for bit: max values and
//! assignments, ln Z and every marginal (linear space and the log-space fallback), samples,
//! and the batched passes. On a CPU without AVX2 (or in CI's forced-scalar run) both sides are
//! scalar and the test still checks that the switch is honoured.

use coordinated_rl::elimination::{EliminationPlan, PlanOptions, instance_rng};
use coordinated_rl::memory::MemoryCap;
use coordinated_rl::rand::RngExt;
use coordinated_rl::rand::rngs::Xoshiro256PlusPlus;
use coordinated_rl::rng::stream_rng;
use coordinated_rl::simd::{self, FORCE_SCALAR_ENV, KernelSet};
use coordinated_rl::{CoordinationGraph, Factor, FactorId, VarId};

/// Where the child writes its results (set by the parent only).
const OUT_ENV: &str = "CRL_KERNEL_PROBE_OUT";

/// `len` factor values in [-3, 3) with some −∞, scaled by `scale`, from the crate's seed stream.
fn values(rng: &mut Xoshiro256PlusPlus, len: usize, scale: f64) -> Vec<f64> {
    (0..len)
        .map(|_| {
            let u: f64 = rng.random();
            if u < 0.04 {
                f64::NEG_INFINITY
            } else {
                scale * (6.0 * u - 3.0)
            }
        })
        .collect()
}

/// Rings of ternary agents with chords and a hub of 20 leaves (a step of more than 16 inputs),
/// and one of binary agents.
fn graphs() -> Vec<(CoordinationGraph, f64)> {
    let mut seed = stream_rng(7, 0);
    let mut out = Vec::new();
    for (n, card, hub, scale) in [
        (30, 3, false, 1.0),
        (12, 3, true, 1.0),
        (40, 2, false, 400.0),
    ] {
        let mut factors = Vec::new();
        let pair = |a: usize, b: usize, seed: &mut Xoshiro256PlusPlus| {
            Factor::new(
                vec![VarId::new(a), VarId::new(b)],
                vec![card, card],
                values(seed, card * card, scale),
            )
            .unwrap()
        };
        for i in 0..n {
            factors.push(pair(i, (i + 1) % n, &mut seed));
            if i % 5 == 0 {
                factors.push(pair(i, (i + n / 2) % n, &mut seed));
            }
        }
        let mut cards = vec![card; n];
        if hub {
            for l in 0..20 {
                cards.push(2);
                factors.push(
                    Factor::new(
                        vec![VarId::new(0), VarId::new(n + l)],
                        vec![card, 2],
                        values(&mut seed, 2 * card, scale),
                    )
                    .unwrap(),
                );
            }
        }
        out.push((CoordinationGraph::new(cards, factors).unwrap(), scale));
    }
    out
}

/// Every result of the workload, as bits (assignments and samples as their values).
fn workload() -> Vec<u64> {
    let bits = |out: &mut Vec<u64>, xs: &[f64]| out.extend(xs.iter().map(|x| x.to_bits()));
    let mut out = Vec::new();
    for (g, (graph, _)) in graphs().iter().enumerate() {
        let plan = EliminationPlan::new(graph, &PlanOptions::default()).unwrap();
        let mut ws = plan.workspace();
        out.push(plan.max(&mut ws).unwrap().to_bits());
        out.extend(ws.assignment().iter().map(|&a| a as u64));
        for beta in [1.0, 0.3, 2.5] {
            out.push(plan.marginals(&mut ws, beta).unwrap().to_bits());
            for v in 0..graph.num_vars() {
                bits(&mut out, ws.var_marginal(VarId::new(v)));
            }
            for (k, f) in graph.factors().iter().enumerate() {
                let mut m = vec![0.0; f.num_entries()];
                ws.copy_factor_marginal(FactorId::new(k), &mut m).unwrap();
                bits(&mut out, &m);
            }
            let mut rng = instance_rng(g as u64, 0);
            for _ in 0..5 {
                let s = plan.sample(&mut ws, beta, &mut rng).unwrap();
                out.extend(s.iter().map(|&a| a as u64));
            }
            out.push(plan.ln_partition(&mut ws, beta).unwrap().to_bits());
        }
        // The batched passes over 9 instances (a full row of lanes and a short one).
        let batch = 9;
        let mut bws = plan.batch_workspace(batch, MemoryCap::DEFAULT).unwrap();
        let mut seed = stream_rng(99, g as u64);
        for b in 0..batch {
            for (k, f) in graph.factors().iter().enumerate() {
                let v = values(
                    &mut seed,
                    f.num_entries(),
                    if b % 2 == 1 { 50.0 } else { 1.0 },
                );
                bws.set_factor_values(b, FactorId::new(k), &v).unwrap();
            }
        }
        bits(&mut out, plan.max_batch(&mut bws).unwrap());
        for b in 0..batch {
            out.extend(bws.assignment(b).iter().map(|&a| a as u64));
        }
        bits(&mut out, plan.ln_partition_batch(&mut bws, 0.7).unwrap());
        bits(&mut out, plan.marginals_batch(&mut bws, 1.3).unwrap());
        for b in 0..batch {
            for v in 0..graph.num_vars() {
                bits(&mut out, bws.var_marginal(b, VarId::new(v)));
            }
        }
        if let Ok(s) = plan.sample_batch(&mut bws, 1.0, 5) {
            out.extend(s.iter().map(|&a| a as u64));
        }
    }
    out
}

#[test]
fn scalar_kernels_give_the_same_bits_as_the_wide_ones() {
    if let Some(path) = std::env::var_os(OUT_ENV) {
        // Child: report the kernel set, then the workload.
        let mut out = vec![simd::kernels() as u64];
        out.extend(workload());
        let text: Vec<String> = out.iter().map(|b| b.to_string()).collect();
        std::fs::write(path, text.join("\n")).unwrap();
        return;
    }
    let here = workload();
    let dir = std::env::temp_dir().join(format!("crl-kernels-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("scalar.txt");
    let status = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "scalar_kernels_give_the_same_bits_as_the_wide_ones",
            "--test-threads=1",
            "--quiet",
        ])
        .env(FORCE_SCALAR_ENV, "1")
        .env(OUT_ENV, &path)
        .status()
        .unwrap();
    assert!(status.success(), "the scalar child failed: {status}");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    let child: Vec<u64> = text.lines().map(|l| l.parse().unwrap()).collect();
    assert_eq!(
        child[0],
        KernelSet::Scalar as u64,
        "{FORCE_SCALAR_ENV}=1 did not force the scalar kernels"
    );
    let child = &child[1..];
    assert_eq!(child.len(), here.len(), "the workloads differ in length");
    if let Some(i) = here.iter().zip(child).position(|(a, b)| a != b) {
        panic!(
            "result {i} differs: {:?} kernels {:#x} ({}), scalar {:#x} ({})",
            simd::kernels(),
            here[i],
            f64::from_bits(here[i]),
            child[i],
            f64::from_bits(child[i])
        );
    }
}
