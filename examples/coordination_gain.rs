//! When coordination pays: LSPI (coordinated, pair basis) against the DR and DVF baselines
//! (independent local learners) as the coupling between machines grows.
//!
//! ```text
//! cargo run --release --example coordination_gain          # defaults: star and ring, 8 agents
//! cargo run --release --example coordination_gain -- --topologies ring --agents 6 --sets 4 \
//!     --fail-bonuses 0,0.5,1 --dead-bonuses 0.3,1 --out /tmp/gain
//! ```
//!
//! SysAdmin's coupling is the failure bonus a machine gets from its parents,
//! (p_fail_bonus·nF + p_dead_bonus·nD)/k added to both its Good→Faulty and its Faulty→Dead
//! probabilities (`SysAdminParams`). Two sweeps start from `SysAdminParams::default()`
//! (p_fail_bonus = 0, p_dead_bonus = 0.30) and change one bonus at a time: `--fail-bonuses`
//! (with p_dead_bonus at its default) and `--dead-bonuses` (with p_fail_bonus at its default).
//!
//! Every point runs the star figure's protocol with the star figure's code
//! (`shared/figure.rs`, `figure::task`): 600·n samples from 40·n random episodes of 15 steps,
//! LSPI with the single and the pair basis, DR, DVF, the factored LP (single basis) and
//! "reboot when dead", each evaluated by 20 runs of 100 steps, over 10 independent sample sets.
//! Two hand-written references join them: "reboot when faulty or dead" (a good local rule) and
//! "reboot with parents" (reboot when the machine or one of its parents is Faulty or Dead, a
//! non-local rule under which no fault spreads). The reported gains are paired by sample set,
//! e.g. (LSPI pair − DR)_s for s = 0..sets, with their mean, standard deviation and standard
//! error; the SVG draws LSPI (pair) − DR, − DVF and − LSPI (single), one row of panels per
//! topology and one panel per sweep. The README's "When coordination pays" reads the results.
//!
//! Seeds: the streams depend on (agents, set, method) only, exactly as in the star figure, so
//! every point of a sweep uses the same random numbers (common random numbers: the curves are
//! smoother than independent runs would give, and the default point reproduces the star
//! figure's values at the same size). The sets are independent of each other.
//!
//! Output: `coordination_gain.{csv,json,svg}` in `--out` (default `results/`), written
//! atomically; the JSON records the full configuration.

#[path = "shared/figure.rs"]
// This example reuses the figure's experiment (`task`, `lp_single_q`, `Stats`, the ticks), not
// its writer or table.
#[allow(dead_code)]
mod figure;

use std::fmt::Write as _;
use std::fs;
use std::io::Write as _;
use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, ValueEnum};
use coordinated_rl::env::sysadmin::{NOOP, REBOOT, Status};
use coordinated_rl::eval::{EvalConfig, derive_seed, evaluate_with_seed};
use coordinated_rl::learn::baselines::DistributedConfig;
use coordinated_rl::learn::lspi::LspiConfig;
use coordinated_rl::mdp::Policy;
use coordinated_rl::planning::LpConfig;
use coordinated_rl::qfunction::LinearQFunction;
use coordinated_rl::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};
use figure::{FigureArgs, Method, Stats};
use rayon::prelude::*;
use serde::Serialize;

/// Network of the study.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
enum TopologyArg {
    /// Machine 0 is the server of all others (the papers' star).
    Star,
    /// One-way ring.
    Ring,
}

/// Sweep SysAdmin's coupling (the failure bonuses) and plot LSPI − DR and LSPI − DVF.
#[derive(Debug, Parser, Serialize)]
#[command(version, about)]
struct Args {
    #[command(flatten)]
    figure: FigureArgs,
    /// Network topologies (comma-separated), one row of panels each.
    #[arg(long, value_enum, value_delimiter = ',', default_values = ["star", "ring"])]
    topologies: Vec<TopologyArg>,
    /// Number of machines (agents), at least 2.
    #[arg(long, default_value_t = 8)]
    agents: usize,
    /// Values of p_fail_bonus for the first sweep (comma-separated, each in [0, 1]);
    /// p_dead_bonus stays at its default.
    #[arg(long, value_delimiter = ',', default_values_t = [0.0, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0])]
    fail_bonuses: Vec<f64>,
    /// Values of p_dead_bonus for the second sweep (comma-separated, each in [0, 1]);
    /// p_fail_bonus stays at its default.
    #[arg(long, value_delimiter = ',', default_values_t = [0.0, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0])]
    dead_bonuses: Vec<f64>,
}

/// The two sweeps: which bonus varies.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
enum Sweep {
    PFailBonus,
    PDeadBonus,
}

impl TopologyArg {
    fn topology(self, n: usize) -> Topology {
        match self {
            TopologyArg::Star => Topology::Star { n },
            TopologyArg::Ring => Topology::Ring { n },
        }
    }
}

impl Sweep {
    const ALL: [Sweep; 2] = [Sweep::PFailBonus, Sweep::PDeadBonus];

    fn key(self) -> &'static str {
        match self {
            Sweep::PFailBonus => "p_fail_bonus",
            Sweep::PDeadBonus => "p_dead_bonus",
        }
    }

    /// The parameters of the point `bonus` of this sweep.
    fn params(self, bonus: f64) -> SysAdminParams {
        let mut p = SysAdminParams::default();
        match self {
            Sweep::PFailBonus => p.p_fail_bonus = bonus,
            Sweep::PDeadBonus => p.p_dead_bonus = bonus,
        }
        p
    }

    /// The varied bonus at its default value.
    fn default_value(self) -> f64 {
        let p = SysAdminParams::default();
        match self {
            Sweep::PFailBonus => p.p_fail_bonus,
            Sweep::PDeadBonus => p.p_dead_bonus,
        }
    }
}

/// The gains reported, as (coordinated method, baseline) keys of [`Point::methods`]: LSPI with
/// the pair basis against the local learners, LSPI with the single basis (same data, no
/// coupled actions), the two hand-written rules, and the model-based LP against the local
/// learners.
const GAINS: [(&str, &str); 7] = [
    ("lspi_pair", "dr"),
    ("lspi_pair", "dvf"),
    ("lspi_pair", "lspi_single"),
    ("lspi_pair", FAULTY_OR_DEAD),
    ("lspi_pair", WITH_PARENTS),
    ("lp_single", "dr"),
    ("lp_single", "dvf"),
];

/// Mean, spread and standard error of one quantity at one point.
#[derive(Clone, Debug, Serialize)]
struct Quantity {
    key: String,
    /// Standard error of the mean, std/√sets.
    sem: f64,
    #[serde(flatten)]
    stats: Stats,
}

impl Quantity {
    fn new(key: String, values: Vec<f64>) -> Quantity {
        let stats = Stats::of(values);
        Quantity {
            key,
            sem: stats.std / (stats.values.len() as f64).sqrt(),
            stats,
        }
    }
}

/// One point of a sweep.
#[derive(Clone, Debug, Serialize)]
struct Point {
    /// "star" or "ring".
    topology: String,
    sweep: Sweep,
    p_fail_bonus: f64,
    p_dead_bonus: f64,
    /// The per-agent value of a machine that never fails over the horizon.
    utopic: f64,
    /// Value per agent of every method.
    methods: Vec<Quantity>,
    /// Paired differences `a-b` of values per agent, set by set.
    gains: Vec<Quantity>,
}

/// Everything the study produces, with the configuration that produced it.
#[derive(Debug, Serialize)]
struct Study<'a> {
    name: &'static str,
    config: &'a Args,
    topologies: Vec<Topology>,
    base_params: SysAdminParams,
    lspi: LspiConfig,
    distributed: DistributedConfig,
    lp: LpConfig,
    points: Vec<Point>,
    wall_seconds: f64,
    threads: usize,
}

fn main() -> ExitCode {
    let args = match Args::try_parse() {
        Ok(args) => args,
        Err(e) if !e.use_stderr() => {
            // --help and --version.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            let msg = e.to_string();
            let line = msg.lines().next().unwrap_or("invalid arguments");
            eprintln!("error: {}", line.trim_start_matches("error: "));
            return ExitCode::from(2);
        }
    };
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", e.to_string().replace('\n', " "));
            ExitCode::from(2)
        }
    }
}

/// Checks the arguments before anything is computed.
fn validate(args: &Args) -> Result<(), String> {
    let fig = &args.figure;
    if fig.sets == 0 || fig.runs == 0 || fig.horizon == 0 {
        return Err("--sets, --runs and --horizon must be at least 1".into());
    }
    if fig.sets > 1000 {
        // The figure's seed layout gives each size 1000 sets.
        return Err(format!("--sets {} exceeds 1000", fig.sets));
    }
    if fig.threads == Some(0) {
        return Err("--threads must be at least 1".into());
    }
    if args.topologies.is_empty() {
        return Err("--topologies needs at least one value".into());
    }
    if args.agents < 2 {
        return Err(format!("--agents {} must be at least 2", args.agents));
    }
    for (flag, list) in [
        ("--fail-bonuses", &args.fail_bonuses),
        ("--dead-bonuses", &args.dead_bonuses),
    ] {
        if list.is_empty() {
            return Err(format!("{flag} needs at least one value"));
        }
        if let Some(b) = list.iter().find(|b| !(0.0..=1.0).contains(*b)) {
            return Err(format!("{flag}: {b} is not a probability in [0, 1]"));
        }
    }
    Ok(())
}

fn run(args: &Args) -> Result<(), Box<dyn std::error::Error>> {
    validate(args)?;
    let out = &args.figure.out;
    fs::create_dir_all(out).map_err(|e| format!("--out {}: {e}", out.display()))?;
    let threads = args
        .figure
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let start = Instant::now();
    let n = args.agents;
    let topologies: Vec<Topology> = args.topologies.iter().map(|t| t.topology(n)).collect();

    // The points: every topology times both sweeps, and the distinct instances behind them
    // (the default point usually appears in both sweeps; it is computed once).
    let points: Vec<(usize, Sweep, f64)> = (0..topologies.len())
        .flat_map(|t| {
            Sweep::ALL.iter().flat_map(move |&s| {
                let list = match s {
                    Sweep::PFailBonus => &args.fail_bonuses,
                    Sweep::PDeadBonus => &args.dead_bonuses,
                };
                list.iter().map(move |&b| (t, s, b))
            })
        })
        .collect();
    let mut distinct: Vec<(usize, SysAdminParams)> = Vec::new();
    let point_instance: Vec<usize> = points
        .iter()
        .map(|&(t, s, b)| {
            let key = (t, s.params(b));
            distinct.iter().position(|q| *q == key).unwrap_or_else(|| {
                distinct.push(key);
                distinct.len() - 1
            })
        })
        .collect();
    let systems: Vec<SysAdmin> = distinct
        .iter()
        .map(|(t, p)| SysAdmin::new(topologies[*t].clone(), p.clone()))
        .collect::<Result<_, _>>()?;

    let methods: Vec<Method> = Method::ALL
        .iter()
        .copied()
        .filter(|m| !(args.figure.no_lp && *m == Method::Lp))
        .collect();
    let lp_qs: Vec<Option<LinearQFunction>> = pool.install(|| {
        systems
            .par_iter()
            .map(|sys| {
                if args.figure.no_lp {
                    Ok(None)
                } else {
                    figure::lp_single_q(sys, &figure::lp_config(&args.figure)).map(Some)
                }
            })
            .collect::<Result<_, coordinated_rl::Error>>()
    })?;
    let tasks: Vec<(usize, usize, Method)> = (0..systems.len())
        .flat_map(|p| {
            let methods = &methods;
            (0..args.figure.sets).flat_map(move |s| methods.iter().map(move |&m| (p, s, m)))
        })
        .collect();
    let values: Vec<f64> = pool.install(|| {
        tasks
            .par_iter()
            .map(|&(p, s, m)| figure::task(&systems[p], n, s, m, &args.figure, lp_qs[p].as_ref()))
            .collect::<Result<_, _>>()
    })?;
    // values_of(p, m)[s]: the value per agent of method m on parameter set p, sample set s.
    let values_of = |p: usize, m: Method| -> Vec<f64> {
        tasks
            .iter()
            .zip(&values)
            .filter(|((tp, _, tm), _)| *tp == p && *tm == m)
            .map(|(_, v)| *v)
            .collect()
    };
    // Two hand-written references that are not lines of the star figure, on stream slots 6
    // and 7 of the figure's seed layout (slots 0..=5 are its methods): the local rule "reboot
    // when faulty or dead", and the same rule extended to "or when a parent is", which needs
    // the parents' statuses and reboots a machine together with its faulty parent.
    let eval = EvalConfig::default()
        .with_discount(SysAdminParams::default().discount)
        .with_runs(args.figure.runs)
        .with_horizon(args.figure.horizon);
    let references: Vec<Vec<Vec<f64>>> = pool.install(|| {
        systems
            .par_iter()
            .map(|sys| {
                let with_parents = RebootWithParents::new(sys);
                (0..2u64)
                    .map(|slot| {
                        (0..args.figure.sets)
                            .map(|s| {
                                let id = (((n as u64) * 1000 + s as u64) * 16 + 6 + slot) * 4 + 1;
                                let seed = derive_seed(args.figure.seed, id);
                                let res = if slot == 0 {
                                    evaluate_with_seed(
                                        sys,
                                        &SysAdminPolicy::RebootWhenFaultyOrDead,
                                        &eval,
                                        seed,
                                    )
                                } else {
                                    evaluate_with_seed(sys, &with_parents, &eval, seed)
                                };
                                res.map(|r| r.mean)
                            })
                            .collect::<Result<Vec<f64>, _>>()
                    })
                    .collect::<Result<Vec<_>, _>>()
            })
            .collect::<Result<_, coordinated_rl::Error>>()
    })?;

    let points: Vec<Point> = points
        .iter()
        .zip(&point_instance)
        .map(|(&(t, sweep, _), &p)| {
            let params = &distinct[p].1;
            let mut methods_q: Vec<Quantity> = methods
                .iter()
                .map(|&m| Quantity::new(m.key().to_string(), values_of(p, m)))
                .collect();
            for (key, vals) in [FAULTY_OR_DEAD, WITH_PARENTS].iter().zip(&references[p]) {
                methods_q.push(Quantity::new(key.to_string(), vals.clone()));
            }
            let per_set = |key: &str| {
                methods_q
                    .iter()
                    .find(|q| q.key == key)
                    .map(|q| q.stats.values.clone())
            };
            let gains = GAINS
                .iter()
                .filter_map(|&(a, b)| {
                    let (va, vb) = (per_set(a)?, per_set(b)?);
                    let diff = va.iter().zip(&vb).map(|(x, y)| x - y).collect();
                    Some(Quantity::new(gain_key(a, b), diff))
                })
                .collect();
            Point {
                topology: topologies[t].name().to_string(),
                sweep,
                p_fail_bonus: params.p_fail_bonus,
                p_dead_bonus: params.p_dead_bonus,
                utopic: systems[p].utopic_value_per_agent_horizon(args.figure.horizon),
                methods: methods_q,
                gains,
            }
        })
        .collect();

    let study = Study {
        name: "coordination_gain",
        config: args,
        topologies,
        base_params: SysAdminParams::default(),
        lspi: figure::lspi_config(&args.figure),
        distributed: DistributedConfig::default().with_discount(SysAdminParams::default().discount),
        lp: LpConfig::default(),
        points,
        wall_seconds: start.elapsed().as_secs_f64(),
        threads,
    };
    write_atomic(&out.join("coordination_gain.csv"), csv(&study).as_bytes())?;
    write_atomic(
        &out.join("coordination_gain.json"),
        serde_json::to_string_pretty(&study)?.as_bytes(),
    )?;
    write_atomic(&out.join("coordination_gain.svg"), plot(&study)?.as_bytes())?;
    print_table(&study);
    Ok(())
}

/// Key of the "reboot when faulty or dead" reference.
const FAULTY_OR_DEAD: &str = "reboot_when_faulty_or_dead";
/// Key of the [`RebootWithParents`] reference.
const WITH_PARENTS: &str = "reboot_with_parents";

/// "Reboot a machine when it or one of its parents is Faulty or Dead": a hand-written rule that
/// is not local (it reads the parents' statuses) and reboots a machine in the same step as its
/// failing parent, so that under a strong p_fail_bonus a fault cannot spread along the network.
struct RebootWithParents {
    parents: Vec<Vec<usize>>,
}

impl RebootWithParents {
    fn new(sys: &SysAdmin) -> RebootWithParents {
        RebootWithParents {
            parents: sys
                .parent_sets()
                .iter()
                .map(|pa| pa.iter().map(|p| p.index()).collect())
                .collect(),
        }
    }
}

impl Policy<Vec<usize>> for RebootWithParents {
    fn act(
        &self,
        state: &Vec<usize>,
        joint_action: &mut [usize],
        _rng: &mut dyn rand::Rng,
    ) -> Result<(), coordinated_rl::Error> {
        let n = self.parents.len();
        if state.len() != 2 * n || joint_action.len() != n {
            return Err(coordinated_rl::Error::ShapeMismatch {
                what: "SysAdmin state and joint action".into(),
                expected: format!("{} and {n} entries", 2 * n),
                got: format!("{} and {}", state.len(), joint_action.len()),
            });
        }
        let failing = |i: usize| state[2 * i] != Status::Good as usize;
        for (i, a) in joint_action.iter_mut().enumerate() {
            let reboot = failing(i) || self.parents[i].iter().any(|&p| failing(p));
            *a = if reboot { REBOOT } else { NOOP };
        }
        Ok(())
    }
}

/// Key of the paired difference a − b.
fn gain_key(a: &str, b: &str) -> String {
    format!("{a}-{b}")
}

/// One line per (point, quantity): the methods' values, the utopic maximum and the gains.
fn csv(study: &Study) -> String {
    let mut csv = String::from(
        "sweep,p_fail_bonus,p_dead_bonus,agents,topology,quantity,mean,std,sem,min,max,sets\n",
    );
    let prefix = |p: &Point| {
        format!(
            "{},{},{},{},{}",
            p.sweep.key(),
            p.p_fail_bonus,
            p.p_dead_bonus,
            study.config.agents,
            p.topology
        )
    };
    for p in &study.points {
        for q in p.methods.iter().chain(&p.gains) {
            csv += &format!(
                "{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{}\n",
                prefix(p),
                q.key,
                q.stats.mean,
                q.stats.std,
                q.sem,
                q.stats.min,
                q.stats.max,
                q.stats.values.len()
            );
        }
        csv += &format!(
            "{},utopic,{:.6},0,0,{:.6},{:.6},1\n",
            prefix(p),
            p.utopic,
            p.utopic,
            p.utopic
        );
    }
    csv
}

/// Writes `contents` to `path` atomically: a temporary file in the same folder, then a rename.
fn write_atomic(path: &Path, contents: &[u8]) -> Result<(), String> {
    let tmp = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or("out")
    ));
    let write = || -> std::io::Result<()> {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(contents)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    };
    write().map_err(|e| {
        let _ = fs::remove_file(&tmp);
        format!("writing {}: {e}", path.display())
    })
}

/// The series drawn in each panel: (gain key parts, label, colour, dash pattern).
const SERIES: [(&str, &str, &str, &str, &str); 3] = [
    ("lspi_pair", "dr", "LSPI (pair) − DR", "#1F77B4", ""),
    ("lspi_pair", "dvf", "LSPI (pair) − DVF", "#FF7F0E", ""),
    (
        "lspi_pair",
        "lspi_single",
        "LSPI (pair) − LSPI (single)",
        "#2CA02C",
        "6 4",
    ),
];

/// A grid of panels, one row per topology and one column per sweep: gain in value per agent
/// against the varied bonus, ±1 standard deviation error bars over the sample sets, the zero
/// line and the bonus's default value marked. The panels of a row share their y-range.
fn plot(study: &Study) -> Result<String, std::fmt::Error> {
    const WIDTH: f64 = 960.0;
    const ROW_H: f64 = 400.0;
    let names: Vec<&str> = study.topologies.iter().map(|t| t.name()).collect();
    let height = 50.0 + ROW_H * names.len() as f64;
    let mut svg = String::new();
    writeln!(
        svg,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{height}" viewBox="0 0 {WIDTH} {height}" font-family="sans-serif">"##
    )?;
    writeln!(
        svg,
        r##"<rect x="0" y="0" width="{WIDTH}" height="{height}" fill="#FFFFFF"/>"##
    )?;
    writeln!(
        svg,
        r##"<text x="{:.1}" y="26" font-size="17" text-anchor="middle">SysAdmin, {} agents: gain of coordination in value per agent (mean ± 1 std over {} sample sets)</text>"##,
        WIDTH / 2.0,
        study.config.agents,
        study.config.figure.sets
    )?;
    let series: Vec<_> = SERIES
        .iter()
        .filter(|s| {
            study.points[0]
                .gains
                .iter()
                .any(|g| g.key == gain_key(s.0, s.1))
        })
        .collect();
    let panel_w = 400.0;
    for (row, name) in names.iter().enumerate() {
        let row_pts: Vec<&Point> = study
            .points
            .iter()
            .filter(|p| p.topology == *name)
            .collect();
        let (mut lo, mut hi) = (0.0f64, 0.0f64);
        for p in &row_pts {
            for g in &p.gains {
                if series.iter().any(|s| g.key == gain_key(s.0, s.1)) {
                    lo = lo.min(g.stats.mean - g.stats.std);
                    hi = hi.max(g.stats.mean + g.stats.std);
                }
            }
        }
        let pad = 0.05 * (hi - lo).max(0.01);
        // Room above the lines for the legend.
        let (y0, y1) = (lo - pad, hi + 0.3 * (hi - lo).max(0.01));
        let top = 60.0 + row as f64 * ROW_H;
        let bottom = top + ROW_H - 90.0;
        for (col, sweep) in Sweep::ALL.iter().enumerate() {
            let pts: Vec<&Point> = row_pts
                .iter()
                .copied()
                .filter(|p| p.sweep == *sweep)
                .collect();
            let bonus = |p: &Point| match sweep {
                Sweep::PFailBonus => p.p_fail_bonus,
                Sweep::PDeadBonus => p.p_dead_bonus,
            };
            let left = 80.0 + col as f64 * (panel_w + 70.0);
            let right = left + panel_w;
            let bmin = pts.iter().map(|p| bonus(p)).fold(f64::INFINITY, f64::min);
            let bmax = pts
                .iter()
                .map(|p| bonus(p))
                .fold(f64::NEG_INFINITY, f64::max);
            let span = (bmax - bmin).max(0.1);
            let (x0, x1) = (bmin - 0.05 * span, bmax + 0.05 * span);
            let sx = |x: f64| left + (x - x0) / (x1 - x0) * (right - left);
            let sy = |y: f64| bottom - (y - y0) / (y1 - y0) * (bottom - top);

            let x_ticks = figure::nice_ticks(x0, x1, 6);
            let y_ticks = figure::nice_ticks(y0, y1, 8);
            svg += r##"<g stroke="#000000" stroke-opacity="0.12" stroke-width="1">"##;
            for t in &x_ticks.values {
                let x = sx(*t);
                write!(
                    svg,
                    r#"<line x1="{x:.1}" y1="{top:.1}" x2="{x:.1}" y2="{bottom:.1}"/>"#
                )?;
            }
            for t in &y_ticks.values {
                let y = sy(*t);
                write!(
                    svg,
                    r#"<line x1="{left:.1}" y1="{y:.1}" x2="{right:.1}" y2="{y:.1}"/>"#
                )?;
            }
            svg += "</g>\n";
            writeln!(
                svg,
                r##"<rect x="{left:.1}" y="{top:.1}" width="{:.1}" height="{:.1}" fill="none" stroke="#000000" stroke-width="1"/>"##,
                right - left,
                bottom - top
            )?;
            // No gain, and the default value of the varied bonus.
            writeln!(
                svg,
                r##"<line x1="{left:.1}" y1="{:.1}" x2="{right:.1}" y2="{:.1}" stroke="#000000" stroke-width="1.5"/>"##,
                sy(0.0),
                sy(0.0)
            )?;
            let d = sweep.default_value();
            if (x0..=x1).contains(&d) {
                writeln!(
                    svg,
                    r##"<line x1="{:.1}" y1="{top:.1}" x2="{:.1}" y2="{bottom:.1}" stroke="#000000" stroke-dasharray="2 3" stroke-width="1"/><text x="{:.1}" y="{:.1}" font-size="11">default</text>"##,
                    sx(d),
                    sx(d),
                    sx(d) + 3.0,
                    bottom - 6.0
                )?;
            }
            svg += r##"<g font-size="12" fill="#000000">"##;
            for t in &x_ticks.values {
                write!(
                    svg,
                    r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
                    sx(*t),
                    bottom + 17.0,
                    x_ticks.label(*t)
                )?;
            }
            for t in &y_ticks.values {
                write!(
                    svg,
                    r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
                    left - 6.0,
                    sy(*t) + 4.0,
                    y_ticks.label(*t)
                )?;
            }
            svg += "</g>\n";
            let other = match sweep {
                Sweep::PFailBonus => format!("p_dead_bonus = {}", study.base_params.p_dead_bonus),
                Sweep::PDeadBonus => format!("p_fail_bonus = {}", study.base_params.p_fail_bonus),
            };
            writeln!(
                svg,
                r#"<text x="{:.1}" y="{:.1}" font-size="13" text-anchor="middle">{}: {} ({})</text>"#,
                (left + right) / 2.0,
                bottom + 38.0,
                name,
                sweep.key(),
                figure::escape(&other)
            )?;
            if col == 0 {
                writeln!(
                    svg,
                    r#"<text transform="translate(24 {:.1}) rotate(-90)" font-size="12" text-anchor="middle">gain in value per agent</text>"#,
                    (top + bottom) / 2.0
                )?;
            }

            for (c, s) in series.iter().enumerate() {
                let (a, b, label, color, dash) = **s;
                let key = gain_key(a, b);
                let line: Vec<(f64, f64, f64)> = pts
                    .iter()
                    .filter_map(|p| {
                        p.gains
                            .iter()
                            .find(|g| g.key == key)
                            .map(|g| (bonus(p), g.stats.mean, g.stats.std))
                    })
                    .collect();
                // A small horizontal offset per series keeps the error bars apart.
                let off = (c as f64 - 1.0) * 4.0;
                let dash_attr = if dash.is_empty() {
                    String::new()
                } else {
                    format!(r#" stroke-dasharray="{dash}""#)
                };
                writeln!(svg, r#"<g stroke="{color}" fill="{color}">"#)?;
                let poly: Vec<String> = line
                    .iter()
                    .map(|&(x, y, _)| format!("{:.1},{:.1}", sx(x) + off, sy(y)))
                    .collect();
                writeln!(
                    svg,
                    r#"<polyline fill="none" stroke-width="2"{dash_attr} points="{}"/>"#,
                    poly.join(" ")
                )?;
                for &(x, y, sd) in &line {
                    let (px, ylo, yhi) = (sx(x) + off, sy(y - sd), sy(y + sd));
                    writeln!(
                        svg,
                        r#"<path stroke-width="1" d="M{px:.1} {ylo:.1}V{yhi:.1}M{:.1} {ylo:.1}H{:.1}M{:.1} {yhi:.1}H{:.1}"/><circle cx="{px:.1}" cy="{:.1}" r="3"/>"#,
                        px - 3.0,
                        px + 3.0,
                        px - 3.0,
                        px + 3.0,
                        sy(y)
                    )?;
                }
                svg += "</g>\n";
                if col == 0 {
                    let y = top + 16.0 + 17.0 * c as f64;
                    writeln!(
                        svg,
                        r#"<line x1="{:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="{color}" stroke-width="2"{dash_attr}/><text x="{:.1}" y="{:.1}" font-size="12">{}</text>"#,
                        left + 10.0,
                        left + 34.0,
                        left + 40.0,
                        y + 4.0,
                        figure::escape(label)
                    )?;
                }
            }
        }
    }
    svg += "</svg>\n";
    Ok(svg)
}

/// The gains and values on the terminal.
fn print_table(study: &Study) {
    let keys: Vec<&str> = study.points[0]
        .gains
        .iter()
        .chain(&study.points[0].methods)
        .map(|q| q.key.as_str())
        .collect();
    print!("{:>5} {:>13} {:>5}", "net", "sweep", "bonus");
    for k in &keys {
        print!(" {:>19}", k);
    }
    println!();
    for p in &study.points {
        let b = match p.sweep {
            Sweep::PFailBonus => p.p_fail_bonus,
            Sweep::PDeadBonus => p.p_dead_bonus,
        };
        print!("{:>5} {:>13} {:>5}", p.topology, p.sweep.key(), b);
        for q in p.gains.iter().chain(&p.methods) {
            print!(" {:>+8.3} ± {:<8.3}", q.stats.mean, q.sem);
        }
        println!();
    }
    println!(
        "(mean ± standard error over {} sets) wall time {:.1} s on {} threads; files in {}",
        study.config.figure.sets,
        study.wall_seconds,
        study.threads,
        study.config.figure.out.display()
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(extra: &[&str]) -> Args {
        Args::try_parse_from(std::iter::once("coordination_gain").chain(extra.iter().copied()))
            .expect("arguments parse")
    }

    #[test]
    fn bad_arguments_are_refused_before_computing() {
        assert!(validate(&parse(&[])).is_ok());
        for bad in [
            &["--agents", "1"][..],
            &["--fail-bonuses", "1.5"],
            &["--dead-bonuses=-0.1"],
            &["--dead-bonuses", "NaN"],
            &["--sets", "0"],
            &["--sets", "1001"],
            &["--threads", "0"],
        ] {
            assert!(validate(&parse(bad)).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn reboot_with_parents_matches_its_definition_on_every_status_pattern() {
        let n = 4;
        for topology in [Topology::Ring { n }, Topology::Star { n }] {
            let sys = SysAdmin::new(topology.clone(), SysAdminParams::default()).unwrap();
            let policy = RebootWithParents::new(&sys);
            // Parents written out independently of `parent_sets`.
            let parent = |i: usize| -> Vec<usize> {
                match topology {
                    Topology::Ring { .. } => vec![(i + n - 1) % n],
                    _ if i == 0 => vec![],
                    _ => vec![0],
                }
            };
            let mut rng = coordinated_rl::eval::stream_rng(0, 0);
            let mut action = vec![9; n];
            for code in 0..3usize.pow(n as u32) {
                let status: Vec<usize> = (0..n).map(|i| code / 3usize.pow(i as u32) % 3).collect();
                let state: Vec<usize> = status.iter().flat_map(|&s| [s, 1]).collect();
                policy.act(&state, &mut action, &mut rng).unwrap();
                for i in 0..n {
                    let want = status[i] > 0 || parent(i).iter().any(|&p| status[p] > 0);
                    assert_eq!(action[i], usize::from(want), "{topology:?} {status:?} {i}");
                }
            }
            assert!(policy.act(&vec![0; 3], &mut action, &mut rng).is_err());
        }
    }

    #[test]
    fn a_small_study_writes_consistent_files() {
        let out =
            std::env::temp_dir().join(format!("coordination_gain_test_{}", std::process::id()));
        let out_s = out.to_str().unwrap();
        let args = parse(&[
            "--agents",
            "3",
            "--sets",
            "2",
            "--runs",
            "2",
            "--horizon",
            "10",
            "--no-lp",
            "--fail-bonuses",
            "0,1",
            "--dead-bonuses",
            "0.3",
            "--out",
            out_s,
        ]);
        run(&args).unwrap();
        let csv = fs::read_to_string(out.join("coordination_gain.csv")).unwrap();
        // 2 topologies × 3 points; per point 5 methods + 2 references + utopic, and the gains
        // whose both sides exist (the LP ones do not).
        let per_point = 5 + 2 + 1 + (GAINS.len() - 2);
        assert_eq!(csv.lines().count(), 1 + 2 * 3 * per_point);
        // Every gain is the mean of the paired differences of its two sides.
        let json: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(out.join("coordination_gain.json")).unwrap())
                .unwrap();
        for p in json["points"].as_array().unwrap() {
            let mean = |key: &str| {
                let list = p["methods"].as_array().unwrap();
                list.iter().find(|q| q["key"] == key).unwrap()["mean"]
                    .as_f64()
                    .unwrap()
            };
            for g in p["gains"].as_array().unwrap() {
                let key = g["key"].as_str().unwrap();
                let (a, b) = key.split_once('-').unwrap();
                let got = g["mean"].as_f64().unwrap();
                assert!((got - (mean(a) - mean(b))).abs() < 1e-12, "{key}: {got}");
            }
        }
        assert!(
            fs::read_to_string(out.join("coordination_gain.svg"))
                .unwrap()
                .ends_with("</svg>\n")
        );
        fs::remove_dir_all(&out).unwrap();
    }
}
