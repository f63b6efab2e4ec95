//! Issue 13, reliability: sizes from input never panic, every allocating layer refuses a
//! configuration whose predicted memory exceeds its cap (naming the number) before
//! allocating, BAYES files are validated, and the examples keep one error style, survive a
//! closed stdout and write their result files as one set.
//!
//! The example tests run the example binaries `cargo test --release` builds next to this test
//! (`target/release/examples/NAME`); each run is a fraction of a second.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::sysadmin::{
    MAX_MACHINES, SysAdmin, SysAdminBasis, SysAdminParams, SysAdminPolicy, Topology,
    sysadmin_basis, sysadmin_state_basis,
};
use coordinated_rl::eval::{EvalConfig, collect_protocol_samples_capped, evaluate_with_seed};
use coordinated_rl::learn::baselines::{DistributedConfig, DistributedScheme, train_distributed};
use coordinated_rl::learn::policy_gradient::{PolicyGradientConfig, policy_gradient};
use coordinated_rl::learn::qlearning::{QLearningConfig, coordinated_q_learning};
use coordinated_rl::mdp::{
    ExactConfig, ExactSolver, Simulator, UniformRandomPolicy, collect_samples_capped,
};
use coordinated_rl::memory::MemoryCap;
use coordinated_rl::planning::{FactoredLp, LpConfig};
use coordinated_rl::qfunction::LinearQFunction;
use coordinated_rl::uai::{BAYES_ROW_TOLERANCE, UaiModel, read_capped};
use coordinated_rl::{Error, Result};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

fn star(n: usize) -> SysAdmin {
    SysAdmin::new(Topology::Star { n }, SysAdminParams::default()).unwrap()
}

fn tiny_cap() -> MemoryCap {
    MemoryCap::from_bytes(1000).unwrap()
}

/// The error is a `ResourceLimit` against `cap` whose message names the predicted number.
fn assert_refused<T: std::fmt::Debug>(r: Result<T>, cap: u128) {
    match r {
        Err(e @ Error::ResourceLimit { .. }) => {
            let Error::ResourceLimit { needed, cap: c, .. } = &e else {
                unreachable!()
            };
            assert_eq!(*c, cap);
            assert!(*needed > cap);
            assert!(e.to_string().contains(&needed.to_string()), "{e}");
        }
        other => panic!("expected ResourceLimit, got {other:?}"),
    }
}

// ----- sizes from input -----

#[test]
fn absurd_topology_sizes_are_refused_not_panics() {
    let m = usize::MAX;
    for t in [
        Topology::Chain { n: m },
        Topology::Ring { n: m },
        Topology::Star { n: m },
        Topology::StarAndRing { n: m },
        Topology::RingOfRings { rings: m },
        // usize::MAX / 3: 3 · rings fits in 64 bits, but not in memory.
        Topology::RingOfRings { rings: m / 3 },
        Topology::Chain {
            n: MAX_MACHINES + 1,
        },
    ] {
        assert!(
            matches!(t.parent_sets(), Err(Error::ResourceLimit { .. })),
            "{t:?}"
        );
        assert!(matches!(
            SysAdmin::new(t, SysAdminParams::default()),
            Err(Error::ResourceLimit { .. })
        ));
    }
    // The boundary itself is accepted.
    assert_eq!(
        Topology::Star { n: MAX_MACHINES }
            .parent_sets()
            .unwrap()
            .len(),
        MAX_MACHINES
    );
}

#[test]
fn evaluation_refuses_absurd_run_counts() {
    let env = star(3);
    let cfg = EvalConfig::default().with_runs(usize::MAX);
    assert_refused(
        evaluate_with_seed(&env, &SysAdminPolicy::RebootWhenDead, &cfg, 0),
        u128::from(MemoryCap::DEFAULT.bytes()),
    );
    let cfg = EvalConfig::default()
        .with_runs(100)
        .with_memory_cap(tiny_cap());
    assert_refused(
        evaluate_with_seed(&env, &SysAdminPolicy::RebootWhenDead, &cfg, 0),
        1000,
    );
    // The prediction grows with what it claims to count.
    let e = EvalConfig::default();
    assert_eq!(
        e.memory_estimate(3, 48, 2).bytes() + std::mem::size_of::<Result<f64>>() as u128,
        e.clone().with_runs(21).memory_estimate(3, 48, 2).bytes()
    );
}

#[test]
fn sample_collection_refuses_before_collecting() {
    let env = star(3);
    let pi = UniformRandomPolicy::new(env.action_counts().to_vec()).unwrap();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(0);
    assert_refused(
        collect_samples_capped(
            &env,
            &pi,
            usize::MAX,
            usize::MAX,
            MemoryCap::DEFAULT,
            &mut rng,
        ),
        u128::from(MemoryCap::DEFAULT.bytes()),
    );
    assert_refused(
        collect_protocol_samples_capped(&env, tiny_cap(), &mut rng),
        1000,
    );
    // Under the default cap the protocol is unchanged: 600 · n samples.
    let corpus = collect_protocol_samples_capped(&env, MemoryCap::DEFAULT, &mut rng).unwrap();
    assert_eq!(corpus.len(), 600 * 3);
}

// ----- every learner, the exact solver and the LP refuse before allocating -----

#[test]
fn learners_refuse_above_their_memory_cap() {
    let env = star(3);
    let mdp = env.to_factored_mdp().unwrap();
    let fresh = || {
        LinearQFunction::new(
            sysadmin_basis(&env, &mdp, SysAdminBasis::Pair).unwrap(),
            &PlanOptions::default(),
        )
        .unwrap()
    };
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);

    let mut q = fresh();
    let before = q.weights().to_vec();
    let pg = PolicyGradientConfig::default().with_memory_cap(tiny_cap());
    assert_refused(policy_gradient(&env, &mut q, &pg, &mut rng), 1000);
    assert_eq!(q.weights(), &before[..], "nothing was trained");
    // The prediction covers at least the score buffer: episodes x length x features f64.
    let k = q.num_features();
    let d = PolicyGradientConfig::default();
    assert!(d.memory_estimate(k).bytes() >= (10 * 100 * k * 8) as u128);
    // The run checks its own (sparse) estimate, below the bound for k features: a cap of
    // exactly that estimate lets a short run through, one byte less refuses it.
    let short = PolicyGradientConfig::default()
        .with_iterations(1)
        .with_episodes_per_iteration(2)
        .with_episode_length(5);
    let own = short.memory_estimate_of(&q).bytes();
    assert!(own < short.memory_estimate(k).bytes(), "{own}");
    for (bytes, ok) in [(own, true), (own - 1, false)] {
        let config = short
            .clone()
            .with_memory_cap(MemoryCap::from_bytes(bytes as u64).unwrap());
        let run = policy_gradient(&env, &mut q.clone(), &config, &mut rng);
        assert_eq!(run.is_ok(), ok, "cap {bytes}: {run:?}");
    }

    let ql = QLearningConfig::default().with_memory_cap(tiny_cap());
    assert_refused(coordinated_q_learning(&env, &mut q, &ql, &mut rng), 1000);

    for scheme in [DistributedScheme::Reward, DistributedScheme::ValueFunction] {
        let dc = DistributedConfig::default().with_memory_cap(tiny_cap());
        assert_refused(
            train_distributed(&env, &env, scheme, &dc, &mut rng).map(|r| r.episode_returns),
            1000,
        );
    }
}

#[test]
fn exact_solver_and_lp_refuse_above_their_memory_cap() {
    let env = star(3);
    let mdp = env.to_factored_mdp().unwrap();
    let exact = ExactConfig::default().with_memory_cap(tiny_cap());
    assert_refused(ExactSolver::new(&mdp, exact).map(|_| ()), 1000);
    // |S|·|A| = 729 · 8: R, Q and the stochastic weights alone are 3 · 5832 f64.
    assert!(ExactSolver::memory_estimate(729, 8, 1).bytes() >= 3 * 5832 * 8);

    let basis = sysadmin_state_basis(&env, &mdp, SysAdminBasis::Single).unwrap();
    let lp = LpConfig::default().with_memory_cap(tiny_cap());
    assert_refused(FactoredLp::new(&mdp, &basis, &lp).map(|_| ()), 1000);
    assert!(FactoredLp::new(&mdp, &basis, &LpConfig::default()).is_ok());
}

#[test]
fn flat_space_message_states_the_product_and_an_alternative() {
    let mdp = star(15).to_factored_mdp().unwrap();
    let e = ExactSolver::new(&mdp, ExactConfig::default()).unwrap_err();
    let text = e.to_string();
    // 9^15 · 2^15 = 18^15.
    assert!(text.contains(&18u128.pow(15).to_string()), "{text}");
    assert!(text.contains("factored"), "{text}");
    let huge = Error::FlatSpaceTooLarge {
        states: u128::MAX,
        joint_actions: 2,
        cap: 1 << 24,
    };
    assert!(huge.to_string().contains("more than 2^128"), "{huge}");
    assert!(!huge.to_string().contains(&u128::MAX.to_string()), "{huge}");
}

// ----- UAI -----

const GOOD_BAYES: &str = "BAYES\n2\n2 2\n2\n1 0\n2 0 1\n2\n0.3 0.7\n4\n0.9 0.1\n0.2 0.8\n";

#[test]
fn bayes_files_are_validated() {
    UaiModel::parse(GOOD_BAYES).unwrap();
    let parse_err = |text: &str| match UaiModel::parse(text) {
        Err(Error::Parse { line, reason, .. }) => (line, reason),
        other => panic!("expected a parse error, got {other:?}"),
    };
    // An unnormalised row, named with its line, function and row.
    let (line, reason) =
        parse_err("BAYES\n2\n2 2\n2\n1 0\n2 0 1\n2\n0.3 0.7\n4\n0.9 0.1\n0.2 0.7\n");
    assert_eq!(line, 11);
    assert!(
        reason.contains("function 1") && reason.contains("row 1"),
        "{reason}"
    );
    // Missing CPT (2 variables, 1 function).
    let (_, reason) = parse_err("BAYES\n2\n2 2\n1\n1 0\n2\n0.5 0.5\n");
    assert!(reason.contains("one function"), "{reason}");
    // Variable 1 is the child of both functions; variable 0 of none.
    let (_, reason) = parse_err("BAYES\n2\n2 2\n2\n1 1\n2 0 1\n2\n0.5 0.5\n4\n0.5 0.5 0.5 0.5\n");
    assert!(reason.contains("variable 1 is the child"), "{reason}");
    // A cycle x0 -> x1 -> x0.
    let (_, reason) =
        parse_err("BAYES\n2\n2 2\n2\n2 1 0\n2 0 1\n4\n0.5 0.5 0.5 0.5\n4\n0.5 0.5 0.5 0.5\n");
    assert!(reason.contains("cycle"), "{reason}");
    // The same files are fine without the checks, and as MARKOV.
    UaiModel::parse_unchecked("BAYES\n2\n2 2\n1\n1 0\n2\n0.5 0.6\n").unwrap();
    UaiModel::parse("MARKOV\n2\n2 2\n1\n1 0\n2\n0.5 0.6\n").unwrap();
}

#[test]
fn bayes_row_tolerance_is_the_stated_one() {
    let row = |a: f64| format!("BAYES\n1\n2\n1\n1 0\n2\n{a} {}\n", 1.0 - a);
    UaiModel::parse(&row(0.25)).unwrap();
    let within = format!(
        "BAYES\n1\n2\n1\n1 0\n2\n0.5 {}\n",
        0.5 + BAYES_ROW_TOLERANCE / 2.0
    );
    UaiModel::parse(&within).unwrap();
    let beyond = format!(
        "BAYES\n1\n2\n1\n1 0\n2\n0.5 {}\n",
        0.5 + 2.0 * BAYES_ROW_TOLERANCE
    );
    assert!(UaiModel::parse(&beyond).is_err());
}

#[test]
fn bayes_validation_agrees_with_an_independent_check() {
    // Random small networks over a fixed DAG x0 -> x1 -> x2, x0 -> x2, with rows that are
    // normalised or perturbed; parse accepts exactly the normalised ones.
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
    use rand::RngExt;
    for _ in 0..200 {
        let perturb = rng.random_bool(0.5);
        let mut rows_ok = true;
        let mut table = |rows: usize| -> String {
            let mut t = Vec::new();
            for _ in 0..rows {
                let p: f64 = rng.random_range(0.0..1.0);
                let mut q = 1.0 - p;
                if perturb && rng.random_bool(0.3) {
                    q += 0.01;
                    rows_ok = false;
                }
                t.push(format!("{p} {q}"));
            }
            format!("{}\n{}\n", 2 * rows, t.join("\n"))
        };
        let body = format!("{}{}{}", table(1), table(2), table(4));
        let text = format!("BAYES\n3\n2 2 2\n3\n1 0\n2 0 1\n3 0 1 2\n{body}");
        assert_eq!(UaiModel::parse(&text).is_ok(), rows_ok, "{text}");
    }
}

#[test]
fn endless_input_is_refused() {
    assert_refused(read_capped(std::io::repeat(0), 1 << 16), 1 << 16);
    let bytes = read_capped(GOOD_BAYES.as_bytes(), GOOD_BAYES.len() as u64).unwrap();
    assert_eq!(bytes, GOOD_BAYES.as_bytes());
    assert!(read_capped(GOOD_BAYES.as_bytes(), GOOD_BAYES.len() as u64 - 1).is_err());
}

// ----- the examples -----

/// `target/<profile>/examples/NAME`, next to this test's `deps` directory.
fn example(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let profile = exe.parent().and_then(Path::parent).unwrap();
    let path = profile.join("examples").join(name);
    assert!(
        path.exists(),
        "{} not built (cargo test builds the examples)",
        path.display()
    );
    path
}

fn data(file: &str) -> String {
    format!("{}/examples/data/{file}", env!("CARGO_MANIFEST_DIR"))
}

/// Runs an example; returns (status, stdout, stderr).
fn run(name: &str, args: &[&str]) -> (i32, String, String) {
    let out = Command::new(example(name))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The run failed with exactly one `error: …` line and status `code`.
fn assert_one_line_error(name: &str, args: &[&str], code: i32) -> String {
    let (status, _, err) = run(name, args);
    assert_eq!(status, code, "{name} {args:?}: {err}");
    assert_eq!(err.lines().count(), 1, "{name} {args:?}: {err}");
    assert!(err.starts_with("error: "), "{name} {args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("crl-rel-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

const U64_MAX: &str = "18446744073709551615";

#[test]
fn examples_refuse_absurd_sizes_with_one_line() {
    for t in ["chain", "ring", "star", "star-and-ring"] {
        assert_one_line_error("sysadmin", &["--topology", t, "--n", U64_MAX], 2);
        assert_one_line_error("lp", &["--topology", t, "--n", U64_MAX], 2);
    }
    assert_one_line_error(
        "sysadmin",
        &[
            "--topology",
            "ring-of-rings",
            "--rings",
            "6148914691236517205",
        ],
        2,
    );
    assert_one_line_error("lp", &["--n", "3", "--runs", U64_MAX], 2);
    let out = temp_dir("sizes");
    let out_s = out.to_str().unwrap();
    for flags in [
        ["--runs", U64_MAX, "--sizes", "3"],
        ["--sets", U64_MAX, "--sizes", "3"],
        ["--sizes", U64_MAX, "--sets", "1"],
    ] {
        let mut args = flags.to_vec();
        args.extend(["--out", out_s]);
        assert_one_line_error("star", &args, 2);
    }
    for flags in [
        ["--runs", U64_MAX, "--rings", "2"],
        ["--sets", U64_MAX, "--rings", "2"],
        ["--rings", U64_MAX, "--sets", "1"],
    ] {
        let mut args = flags.to_vec();
        args.extend(["--out", out_s]);
        assert_one_line_error("ring_of_rings", &args, 2);
    }
    let grid = data("grid3x3.uai");
    let e = assert_one_line_error(
        "uai",
        &[&grid, "--task", "SAMPLE", "--samples", "100000000000000"],
        2,
    );
    assert!(e.contains("bytes"), "{e}");
    let e = assert_one_line_error(
        "sysadmin",
        &["--learner", "lspi", "--threads", "100000", "--samples", "1"],
        2,
    );
    assert!(e.contains("100000"), "{e}");
    let e = assert_one_line_error("sysadmin", &["--memory-cap", "lots"], 2);
    assert!(e.contains("lots"), "{e}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn examples_report_library_errors_in_one_line() {
    let dir = temp_dir("uai");
    std::fs::create_dir_all(&dir).unwrap();
    // A model whose one table needs 2^30 entries: refused by the reader, one line, status 2.
    let big = dir.join("big.uai");
    let vars = vec!["2"; 30].join(" ");
    let scope: Vec<String> = (0..30).map(|i| i.to_string()).collect();
    std::fs::write(
        &big,
        format!("MARKOV\n30\n{vars}\n1\n30 {}\n", scope.join(" ")),
    )
    .unwrap();
    let e = assert_one_line_error("uai", &[big.to_str().unwrap()], 2);
    assert!(e.contains("big.uai"), "{e}");
    let bad = dir.join("unnormalised.uai");
    std::fs::write(&bad, "BAYES\n1\n2\n1\n1 0\n2\n0.5 0.6\n").unwrap();
    let e = assert_one_line_error("uai", &[bad.to_str().unwrap()], 2);
    assert!(e.contains("sum to"), "{e}");
    let e = assert_one_line_error("uai", &["/dev/zero", "--max-input", "1M"], 2);
    assert!(e.contains("1048576"), "{e}");
    assert_one_line_error("lp", &["--n", "0"], 2);
    assert_one_line_error("custom_mdp", &["--n", "9"], 2);
    assert_one_line_error("sysadmin", &["--no-such-flag"], 2);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn reference_policies_are_evaluated_at_any_size() {
    let (status, out, err) = run(
        "sysadmin",
        &[
            "--learner",
            "heuristic",
            "--topology",
            "star",
            "--n",
            "15",
            "--json",
        ],
    );
    assert_eq!(status, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["evaluation"], "monte-carlo");
    let value = v["value_per_agent"].as_f64().unwrap();
    assert!(value > 0.0 && value < v["utopic_value_per_agent_100"].as_f64().unwrap());
    assert!(v["value_per_agent_infinite"].is_null());
    // Where the flat space fits, the exact values come along, and the Monte-Carlo value is
    // the one the figures use.
    let (status, out, _) = run(
        "sysadmin",
        &[
            "--learner",
            "heuristic",
            "--topology",
            "star",
            "--n",
            "3",
            "--json",
        ],
    );
    assert_eq!(status, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["evaluation"], "exact");
    assert!(v["value_per_agent_infinite"].as_f64().is_some());
    assert!(v["value_per_agent"].as_f64().is_some());
    // The optimal policy needs the flat space: refused with the product and an alternative.
    let e = assert_one_line_error("sysadmin", &["--learner", "exact", "--n", "15"], 2);
    assert!(
        e.contains(&18u128.pow(15).to_string()) && e.contains("factored"),
        "{e}"
    );
}

#[test]
fn closed_or_full_stdout_never_panics() {
    // A reader that goes away: the example ends quietly with status 0.
    let grid = data("grid3x3.uai");
    let mut child = Command::new(example("uai"))
        .args([&grid, "--task", "SAMPLE", "--samples", "200000"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = [0u8; 16];
    child
        .stdout
        .as_mut()
        .unwrap()
        .read_exact(&mut first)
        .unwrap();
    drop(child.stdout.take());
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(0), "{err}");
    assert!(err.is_empty(), "{err}");

    // A full device: one line, status 2.
    if Path::new("/dev/full").exists() {
        for (name, args) in [
            ("sysadmin", vec![]),
            ("lp", vec!["--n", "3"]),
            ("uai", vec![grid.as_str()]),
            ("custom_mdp", vec!["--n", "1"]),
        ] {
            let full = std::fs::OpenOptions::new()
                .write(true)
                .open("/dev/full")
                .unwrap();
            let out = Command::new(example(name))
                .args(&args)
                .stdout(full)
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{name}: {err}");
            assert_eq!(err.lines().count(), 1, "{name}: {err}");
            assert!(
                err.starts_with("error: cannot write to standard output"),
                "{err}"
            );
        }
    }
}

/// The manifest of `name` in `dir` matches the files (sizes), and no temporary file is left.
fn assert_complete_set(dir: &Path, name: &str) -> serde_json::Value {
    let m: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join(format!("{name}.manifest.json"))).unwrap(),
    )
    .unwrap();
    assert_eq!(m["complete"], true);
    let files = m["files"].as_array().unwrap();
    assert_eq!(files.len(), 3);
    for f in files {
        let path = dir.join(f["name"].as_str().unwrap());
        assert_eq!(
            std::fs::metadata(&path).unwrap().len(),
            f["bytes"].as_u64().unwrap()
        );
    }
    for entry in std::fs::read_dir(dir).unwrap() {
        let file = entry.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!file.contains(".tmp"), "temporary file {file} left");
    }
    m
}

#[test]
fn star_writes_one_complete_set_and_survives_a_kill() {
    let out = temp_dir("star");
    let out_s = out.to_str().unwrap();
    let quick = [
        "--sizes",
        "3",
        "--sets",
        "1",
        "--runs",
        "2",
        "--horizon",
        "10",
        "--no-lp",
        "--threads",
        "1",
        "--out",
        out_s,
    ];
    // Stale temporary files of killed runs, in the old and the new naming.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("star.svg.tmp"), "old").unwrap();
    std::fs::write(out.join(".star.star.json.tmp-1"), "old").unwrap();
    let (status, _, err) = run("star", &quick);
    assert_eq!(status, 0, "{err}");
    let first = assert_complete_set(&out, "star");

    // A slower run killed while it computes leaves the previous set, complete.
    // Slow enough (tens of seconds) that the kill at 300 ms lands while it computes.
    let slow = [
        "--sizes",
        "3,4,5,6,7,8,9,10,11,12,13,14,15",
        "--sets",
        "10",
        "--threads",
        "1",
        "--out",
        out_s,
    ];
    let mut child = Command::new(example("star"))
        .args(slow)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(300));
    child.kill().unwrap();
    child.wait().unwrap();
    assert_eq!(assert_complete_set(&out, "star"), first);

    // `--out` that cannot be a directory is refused at once, naming the path.
    let file = out.join("a-file");
    std::fs::write(&file, "x").unwrap();
    let bad = file.join("sub");
    let e = assert_one_line_error(
        "star",
        &[
            "--sizes",
            "3",
            "--sets",
            "1",
            "--out",
            bad.to_str().unwrap(),
        ],
        2,
    );
    assert!(e.contains(bad.to_str().unwrap()), "{e}");
    let _ = std::fs::remove_dir_all(&out);
}
