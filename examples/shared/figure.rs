//! The experiment behind the papers' SysAdmin figures, shared by the `star` and `ring_of_rings`
//! examples: for every network size and every method, the spec's protocol repeated over
//! independent sample sets, written as CSV, JSON and an SVG plot.
//!
//! Every stochastic step draws from its own stream `derive_seed(seed, id)` where `id` encodes
//! (size, sample set, method, purpose), so results are identical whatever the thread count.
//!
//! Before computing anything, [`run`] checks the flags (counts, `--threads`, the predicted
//! memory of the task list and of the evaluations against `--memory-cap`) and creates `--out`.
//! The files are written as one set ([`cli::ResultSet`]): `<name>.csv`, `<name>.json` and
//! `<name>.svg` go to temporary names first, are renamed into place together, and
//! `<name>.manifest.json` (each file's size and FNV-1a hash) is written last; a run killed
//! before it finishes leaves the previous files, or a set without a manifest, and no temporary
//! file once a later run has finished.

#[path = "cli.rs"]
pub mod cli;

use std::io::{IsTerminal, Write as _};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use clap::Args;
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::sysadmin::sysadmin_state_basis;
use coordinated_rl::env::sysadmin::{SysAdminBasis, sysadmin_basis};
use coordinated_rl::eval::{
    EvalConfig, collect_protocol_samples_capped, derive_seed, evaluate_with_seed, stream_rng,
};
use coordinated_rl::learn::baselines::{DistributedConfig, DistributedScheme, train_distributed};
use coordinated_rl::learn::lspi::{LspiConfig, lspi};
use coordinated_rl::memory::{MemoryCap, MemoryEstimate};
use coordinated_rl::planning::{FactoredLp, LpConfig, lp_q_function};
use coordinated_rl::qfunction::{GreedyPolicy, LinearQFunction};
use coordinated_rl::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};
use rayon::prelude::*;
use serde::Serialize;

/// Options shared by the figure examples.
#[derive(Clone, Debug, Args, Serialize)]
pub struct FigureArgs {
    /// Independent sample sets (training repetitions) per size and method.
    #[arg(long, default_value_t = 10)]
    pub sets: usize,
    /// Monte-Carlo runs of the evaluation protocol per learned policy.
    #[arg(long, default_value_t = 20)]
    pub runs: usize,
    /// Steps per evaluation run.
    #[arg(long, default_value_t = 100)]
    pub horizon: usize,
    /// Master seed; every result is a function of it.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Output folder for the CSV, JSON and SVG files.
    #[arg(long, default_value = "results")]
    pub out: PathBuf,
    /// Skip the LP line (model-based planner).
    #[arg(long)]
    pub no_lp: bool,
    /// Cap on the predicted memory of each computation (`4G`, `512M`, ...): refused before
    /// allocating when above it.
    #[arg(long, default_value = "4G", value_parser = cli::parse_memory_cap)]
    pub memory_cap: MemoryCap,
}

/// The lines of a figure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    LspiSingle,
    LspiPair,
    Dr,
    Dvf,
    Lp,
    RebootWhenDead,
}

impl Method {
    pub const ALL: [Method; 6] = [
        Method::LspiSingle,
        Method::LspiPair,
        Method::Lp,
        Method::Dr,
        Method::Dvf,
        Method::RebootWhenDead,
    ];

    pub fn label(self) -> &'static str {
        match self {
            Method::LspiSingle => "LSPI (single basis)",
            Method::LspiPair => "LSPI (pair basis)",
            Method::Dr => "DR",
            Method::Dvf => "DVF",
            Method::Lp => "LP (single basis)",
            Method::RebootWhenDead => "reboot when dead",
        }
    }

    pub fn key(self) -> &'static str {
        match self {
            Method::LspiSingle => "lspi_single",
            Method::LspiPair => "lspi_pair",
            Method::Dr => "dr",
            Method::Dvf => "dvf",
            Method::Lp => "lp_single",
            Method::RebootWhenDead => "reboot_when_dead",
        }
    }
}

/// Mean, standard deviation, min and max of one line at one size, over the sample sets.
#[derive(Clone, Debug, Serialize)]
pub struct Stats {
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
    pub values: Vec<f64>,
}

impl Stats {
    /// The statistics of `values` (sample standard deviation; 0 for a single value).
    pub fn of(values: Vec<f64>) -> Stats {
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = if values.len() > 1 {
            values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
        } else {
            0.0
        };
        Stats {
            mean,
            std: var.sqrt(),
            min: values.iter().cloned().fold(f64::INFINITY, f64::min),
            max: values.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
            values,
        }
    }
}

/// One size of the figure.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub agents: usize,
    pub topology: String,
    pub utopic: f64,
    pub methods: Vec<(String, Stats)>,
}

/// Everything a figure run produces, with the configuration that produced it.
#[derive(Clone, Debug, Serialize)]
pub struct Figure {
    pub name: String,
    pub config: FigureArgs,
    pub params: SysAdminParams,
    pub lspi: LspiConfig,
    pub distributed: DistributedConfig,
    pub lp: LpConfig,
    pub rows: Vec<Row>,
    pub wall_seconds: f64,
    pub threads: usize,
}

/// The LP line's greedy Q-function on `sys`: the factored LP with the single basis, solved once
/// (it is deterministic).
pub fn lp_single_q(
    sys: &SysAdmin,
    config: &LpConfig,
) -> Result<LinearQFunction, coordinated_rl::Error> {
    let mdp = sys.to_factored_mdp()?;
    let basis = sysadmin_state_basis(sys, &mdp, SysAdminBasis::Single)?;
    let sol = FactoredLp::new(&mdp, &basis, config)?.solve()?;
    lp_q_function(&mdp, &basis, &sol.weights, &PlanOptions::default())
}

/// Value per agent of one (size, set, method) task on `sys` (whatever its parameters); `size`
/// only enters the seeds, so instances given the same `size` share their random streams.
pub fn task(
    sys: &SysAdmin,
    size: usize,
    set: usize,
    method: Method,
    args: &FigureArgs,
    lp_q: Option<&LinearQFunction>,
) -> Result<f64, coordinated_rl::Error> {
    // Wrapping arithmetic: the same ids as plain arithmetic wherever that does not overflow.
    let id = |purpose: u64| {
        let m = Method::ALL.iter().position(|&x| x == method).unwrap_or(0) as u64;
        derive_seed(
            args.seed,
            (size as u64)
                .wrapping_mul(1000)
                .wrapping_add(set as u64)
                .wrapping_mul(16)
                .wrapping_add(m)
                .wrapping_mul(4)
                .wrapping_add(purpose),
        )
    };
    let eval = eval_config(args);
    let mdp_q = |kind| -> Result<f64, coordinated_rl::Error> {
        let mdp = sys.to_factored_mdp()?;
        let basis = sysadmin_basis(sys, &mdp, kind)?;
        let mut q = LinearQFunction::new(basis, &PlanOptions::default())?;
        // The sample set depends on (size, set) only: both bases learn from the same data.
        let stream = (size as u64).wrapping_mul(1000).wrapping_add(set as u64);
        let data = collect_protocol_samples_capped(
            sys,
            args.memory_cap,
            &mut stream_rng(args.seed, stream),
        )?;
        lspi(&mut q, &data, &lspi_config(args))?;
        Ok(evaluate_with_seed(sys, &GreedyPolicy::new(q), &eval, id(1))?.mean)
    };
    match method {
        Method::LspiSingle => mdp_q(SysAdminBasis::Single),
        Method::LspiPair => mdp_q(SysAdminBasis::Pair),
        Method::Dr | Method::Dvf => {
            let scheme = if method == Method::Dr {
                DistributedScheme::Reward
            } else {
                DistributedScheme::ValueFunction
            };
            let report = train_distributed(
                sys,
                sys,
                scheme,
                &distributed_config(args),
                &mut stream_rng(id(0), 0),
            )?;
            Ok(evaluate_with_seed(sys, &report.policy, &eval, id(1))?.mean)
        }
        Method::Lp => {
            let q = lp_q
                .ok_or_else(|| coordinated_rl::Error::InvalidConfig {
                    field: "--no-lp".into(),
                    value: "set".into(),
                    reason: "the LP line was not solved".into(),
                })?
                .clone();
            Ok(evaluate_with_seed(sys, &GreedyPolicy::new(q), &eval, id(1))?.mean)
        }
        Method::RebootWhenDead => {
            Ok(evaluate_with_seed(sys, &SysAdminPolicy::RebootWhenDead, &eval, id(1))?.mean)
        }
    }
}

/// The evaluation protocol of the figure's flags.
fn eval_config(args: &FigureArgs) -> EvalConfig {
    EvalConfig::default()
        .with_discount(SysAdminParams::default().discount)
        .with_runs(args.runs)
        .with_horizon(args.horizon)
        .with_memory_cap(args.memory_cap)
}

/// The DR/DVF settings (the defaults, under the run's memory cap).
fn distributed_config(args: &FigureArgs) -> DistributedConfig {
    DistributedConfig::default()
        .with_discount(SysAdminParams::default().discount)
        .with_memory_cap(args.memory_cap)
}

/// The LP settings (the defaults, under the run's memory cap).
/// The LSPI config of a figure run (the defaults under its memory cap).
pub fn lspi_config(args: &FigureArgs) -> LspiConfig {
    LspiConfig::default()
        .with_discount(SysAdminParams::default().discount)
        .with_memory_cap(args.memory_cap)
}

/// The LP config of a figure run (its memory cap).
pub fn lp_config(args: &FigureArgs) -> LpConfig {
    LpConfig::default().with_memory_cap(args.memory_cap)
}

/// A one-line progress report on stderr (`name [mm:ss] done/total tasks`), drawn only when
/// stderr is a terminal and at most every 100 ms.
pub struct Progress {
    name: String,
    total: usize,
    start: Instant,
    visible: bool,
    /// Tasks done and when the line was last drawn.
    state: Mutex<(usize, Option<Instant>)>,
}

impl Progress {
    pub fn new(name: &str, total: usize) -> Progress {
        Progress {
            name: name.to_string(),
            total,
            start: Instant::now(),
            visible: std::io::stderr().is_terminal(),
            state: Mutex::new((0, None)),
        }
    }

    pub fn inc(&self) {
        let Ok(mut state) = self.state.lock() else {
            return;
        };
        state.0 += 1;
        let due = state
            .1
            .is_none_or(|t| t.elapsed().as_millis() >= 100 || state.0 == self.total);
        if self.visible && due {
            state.1 = Some(Instant::now());
            let secs = self.start.elapsed().as_secs();
            // A progress line that cannot be drawn is not worth a panic.
            let _ = write!(
                std::io::stderr(),
                "\r{} [{:02}:{:02}] {}/{} tasks",
                self.name,
                secs / 60,
                secs % 60,
                state.0,
                self.total
            );
        }
    }

    /// Clears the line.
    pub fn finish(&self) {
        if self.visible {
            let _ = write!(std::io::stderr(), "\r\x1b[2K");
        }
    }
}

/// Runs the figure over `instances` (agents on the x-axis, network) and writes its files.
pub fn run(
    name: &str,
    instances: Vec<(usize, Topology)>,
    args: &FigureArgs,
) -> Result<Figure, cli::Failure> {
    if args.sets == 0 || args.runs == 0 || args.horizon == 0 {
        return Err(cli::Failure::input(
            "--sets, --runs and --horizon must be at least 1",
        ));
    }
    if instances.is_empty() {
        return Err(cli::Failure::input("no network size given"));
    }
    // Everything the flags decide is checked before the first computation.
    let out = cli::prepare_out_dir(&args.out)?;
    let threads = cli::thread_count(args.threads, args.memory_cap)?;
    let methods: Vec<Method> = Method::ALL
        .iter()
        .copied()
        .filter(|m| !(args.no_lp && *m == Method::Lp))
        .collect();
    let num_tasks = (instances.len() as u128)
        .saturating_mul(args.sets as u128)
        .saturating_mul(methods.len() as u128);
    let mut need = MemoryEstimate::new(format!("{num_tasks} figure tasks"));
    need.add_u128::<((usize, usize, Method), f64)>(num_tasks);
    args.memory_cap.check(&need)?;
    let systems: Vec<SysAdmin> = instances
        .iter()
        .map(|(_, t)| SysAdmin::new(t.clone(), SysAdminParams::default()))
        .collect::<Result<_, _>>()?;
    let eval = eval_config(args);
    eval.validate()?;
    for sys in &systems {
        let n = sys.num_machines();
        args.memory_cap
            .check(&eval.memory_estimate(n, n.saturating_mul(16), threads))?;
    }
    let pool = cli::thread_pool(threads)?;
    let start = Instant::now();

    // The model-based LP line: one solve per size (deterministic), shared by all sets.
    let lp_qs: Vec<Option<LinearQFunction>> = pool.install(|| {
        systems
            .par_iter()
            .map(
                |sys| -> Result<Option<LinearQFunction>, coordinated_rl::Error> {
                    if args.no_lp {
                        return Ok(None);
                    }
                    lp_single_q(sys, &lp_config(args)).map(Some)
                },
            )
            .collect::<Result<_, _>>()
    })?;

    let tasks: Vec<(usize, usize, Method)> = (0..systems.len())
        .flat_map(|i| (0..args.sets).flat_map(move |s| Method::ALL.map(|m| (i, s, m))))
        .filter(|(_, _, m)| methods.contains(m))
        .collect();
    let progress = Progress::new(name, tasks.len());
    let values: Vec<f64> = pool.install(|| {
        tasks
            .par_iter()
            .map(|&(i, s, m)| {
                let v = task(&systems[i], instances[i].0, s, m, args, lp_qs[i].as_ref());
                progress.inc();
                v
            })
            .collect::<Result<_, _>>()
    })?;
    progress.finish();

    let mut rows = Vec::new();
    for (i, (agents, topology)) in instances.iter().enumerate() {
        let mut row = Row {
            agents: *agents,
            topology: topology.name().to_string(),
            utopic: systems[i].utopic_value_per_agent_horizon(args.horizon),
            methods: Vec::new(),
        };
        for &m in &methods {
            let vals: Vec<f64> = tasks
                .iter()
                .zip(&values)
                .filter(|((ti, _, tm), _)| *ti == i && *tm == m)
                .map(|(_, v)| *v)
                .collect();
            row.methods.push((m.key().to_string(), Stats::of(vals)));
        }
        rows.push(row);
    }
    let figure = Figure {
        name: name.to_string(),
        config: args.clone(),
        params: SysAdminParams::default(),
        lspi: lspi_config(args),
        distributed: distributed_config(args),
        lp: lp_config(args),
        rows,
        wall_seconds: start.elapsed().as_secs_f64(),
        threads,
    };
    write_outputs(&figure, &methods, &out)?;
    Ok(figure)
}

/// Writes the CSV, JSON and SVG of `fig` into `out` as one set (see the module docs).
fn write_outputs(fig: &Figure, methods: &[Method], out: &Path) -> Result<(), cli::Failure> {
    let mut set = cli::ResultSet::new(out, &fig.name);
    let mut csv = String::from("agents,topology,method,mean,std,min,max,sets\n");
    for row in &fig.rows {
        for (key, st) in &row.methods {
            csv += &format!(
                "{},{},{},{:.6},{:.6},{:.6},{:.6},{}\n",
                row.agents,
                row.topology,
                key,
                st.mean,
                st.std,
                st.min,
                st.max,
                st.values.len()
            );
        }
        csv += &format!(
            "{},{},utopic,{:.6},0,{:.6},{:.6},1\n",
            row.agents, row.topology, row.utopic, row.utopic, row.utopic
        );
    }
    let json = serde_json::to_string_pretty(fig)
        .map_err(|e| cli::Failure::internal(format!("serialising {}.json: {e}", fig.name)))?;
    let svg = plot(fig, methods)
        .map_err(|e| cli::Failure::internal(format!("drawing {}.svg: {e}", fig.name)))?;
    set.add(&format!("{}.csv", fig.name), csv.as_bytes())?;
    set.add(&format!("{}.json", fig.name), json.as_bytes())?;
    set.add(&format!("{}.svg", fig.name), svg.as_bytes())?;
    set.commit()
}

/// One line of a [`Chart`]: its legend label and its points (agents, mean, std).
pub struct Line {
    pub label: String,
    pub points: Vec<(f64, f64, f64)>,
}

/// What [`plot_chart`] draws: coloured lines with error bars, and a thin black reference line
/// (the utopic maximum, the exact optimum) without them.
pub struct Chart {
    pub title: String,
    pub y_label: String,
    pub lines: Vec<Line>,
    pub reference: Option<Line>,
    /// Room left below the lowest line for the legend, as a share of the data range.
    pub legend_room: f64,
}

/// The figure as SVG: value per agent against the number of agents, one line per method with
/// ±1 standard-deviation error bars over the sample sets, and the utopic maximum.
fn plot(fig: &Figure, methods: &[Method]) -> Result<String, std::fmt::Error> {
    let lines = methods
        .iter()
        .map(|&m| Line {
            label: m.label().to_string(),
            points: fig
                .rows
                .iter()
                .map(|r| {
                    let st = &r
                        .methods
                        .iter()
                        .find(|(k, _)| k == m.key())
                        .expect("method")
                        .1;
                    (r.agents as f64, st.mean, st.std)
                })
                .collect(),
        })
        .collect();
    plot_chart(&Chart {
        title: format!(
            "SysAdmin {}: estimated value per agent",
            fig.name.replace('_', "-")
        ),
        y_label: "estimated value per agent (100 steps, γ = 0.95)".to_string(),
        lines,
        reference: Some(Line {
            label: "utopic maximum".to_string(),
            points: fig
                .rows
                .iter()
                .map(|r| (r.agents as f64, r.utopic, 0.0))
                .collect(),
        }),
        legend_room: 0.45,
    })
}

/// A chart as SVG: axes with ticks and a light grid, the lines, and a legend in the lower
/// right corner.
///
/// Hand-written (a few dozen SVG elements) rather than drawn with a plotting crate, so that the
/// examples' first build stays small.
pub fn plot_chart(chart: &Chart) -> Result<String, std::fmt::Error> {
    use std::fmt::Write as _;
    const WIDTH: f64 = 800.0;
    const HEIGHT: f64 = 560.0;
    // Plot area (pixels): room on the left for the y labels, below for the x labels, above for
    // the title.
    let (left, right, top, bottom) = (80.0, 786.0, 44.0, 508.0);

    let all = || {
        chart
            .lines
            .iter()
            .chain(&chart.reference)
            .flat_map(|l| &l.points)
    };
    let (x0, x1) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
        (a.min(p.0 - 0.5), b.max(p.0 + 0.5))
    });
    if !(x0.is_finite() && x1.is_finite()) {
        return Err(std::fmt::Error);
    }
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for &(_, mean, std) in all() {
        lo = lo.min(mean - std);
        hi = hi.max(mean + std);
    }
    let pad = 0.05 * (hi - lo).max(0.1);
    // Room below the lowest line for the legend.
    let legend_room = chart.legend_room * (hi - lo).max(0.1);
    let (y0, y1) = (lo - legend_room, hi + pad);
    let sx = |x: f64| left + (x - x0) / (x1 - x0) * (right - left);
    let sy = |y: f64| bottom - (y - y0) / (y1 - y0) * (bottom - top);

    let mut svg = String::new();
    writeln!(
        svg,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" viewBox="0 0 {WIDTH} {HEIGHT}" font-family="sans-serif">"##
    )?;
    writeln!(
        svg,
        r##"<rect x="0" y="0" width="{WIDTH}" height="{HEIGHT}" fill="#FFFFFF"/>"##
    )?;
    writeln!(
        svg,
        r##"<text x="{:.1}" y="28" font-size="20" text-anchor="middle">{}</text>"##,
        WIDTH / 2.0,
        escape(&chart.title)
    )?;

    // Grid, ticks and tick labels.
    // The agent axis counts machines: whole-number ticks only.
    let x_ticks = integer_ticks(x0, x1, 10);
    let y_ticks = nice_ticks(y0, y1, 10);
    svg += r##"<g stroke="#000000" stroke-opacity="0.12" stroke-width="1">"##;
    svg += "\n";
    for t in &x_ticks.values {
        let x = sx(*t);
        writeln!(
            svg,
            r#"<line x1="{x:.1}" y1="{top:.1}" x2="{x:.1}" y2="{bottom:.1}"/>"#
        )?;
    }
    for t in &y_ticks.values {
        let y = sy(*t);
        writeln!(
            svg,
            r#"<line x1="{left:.1}" y1="{y:.1}" x2="{right:.1}" y2="{y:.1}"/>"#
        )?;
    }
    svg += "</g>\n";
    writeln!(
        svg,
        r##"<g stroke="#000000" stroke-width="1"><line x1="{left:.1}" y1="{bottom:.1}" x2="{right:.1}" y2="{bottom:.1}"/><line x1="{left:.1}" y1="{top:.1}" x2="{left:.1}" y2="{bottom:.1}"/>"##
    )?;
    for t in &x_ticks.values {
        let x = sx(*t);
        writeln!(
            svg,
            r#"<line x1="{x:.1}" y1="{bottom:.1}" x2="{x:.1}" y2="{:.1}"/>"#,
            bottom + 5.0
        )?;
    }
    for t in &y_ticks.values {
        let y = sy(*t);
        writeln!(
            svg,
            r#"<line x1="{:.1}" y1="{y:.1}" x2="{left:.1}" y2="{y:.1}"/>"#,
            left - 5.0
        )?;
    }
    svg += "</g>\n";
    svg += r##"<g font-size="12" fill="#000000">"##;
    svg += "\n";
    for t in &x_ticks.values {
        writeln!(
            svg,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            sx(*t),
            bottom + 19.0,
            x_ticks.label(*t)
        )?;
    }
    for t in &y_ticks.values {
        writeln!(
            svg,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"#,
            left - 8.0,
            sy(*t) + 4.0,
            y_ticks.label(*t)
        )?;
    }
    svg += "</g>\n";
    writeln!(
        svg,
        r#"<text x="{:.1}" y="{:.1}" font-size="13" text-anchor="middle">number of agents</text>"#,
        (left + right) / 2.0,
        HEIGHT - 14.0
    )?;
    writeln!(
        svg,
        r#"<text transform="translate(20 {:.1}) rotate(-90)" font-size="13" text-anchor="middle">{}</text>"#,
        (top + bottom) / 2.0,
        escape(&chart.y_label)
    )?;

    // The lines: mean with ±1 std error bars, then the utopic maximum.
    let palette = [
        "#1F77B4", "#FF7F0E", "#2CA02C", "#D62728", "#9467BD", "#8C564B", "#E377C2", "#7F7F7F",
        "#BCBD22", "#17BECF",
    ];
    let mut legend: Vec<(&str, &str, f64)> = Vec::new();
    for (c, l) in chart.lines.iter().enumerate() {
        let color = palette[c % palette.len()];
        let pts = &l.points;
        writeln!(svg, r#"<g stroke="{color}" fill="{color}">"#)?;
        let line: Vec<String> = pts
            .iter()
            .map(|&(x, y, _)| format!("{:.1},{:.1}", sx(x), sy(y)))
            .collect();
        writeln!(
            svg,
            r#"<polyline fill="none" stroke-width="2" points="{}"/>"#,
            line.join(" ")
        )?;
        for &(x, y, s) in pts {
            let (px, lo, hi) = (sx(x), sy(y - s), sy(y + s));
            writeln!(
                svg,
                r#"<path stroke-width="1" d="M{px:.1} {lo:.1}V{hi:.1}M{:.1} {lo:.1}H{:.1}M{:.1} {hi:.1}H{:.1}"/><circle cx="{px:.1}" cy="{:.1}" r="3"/>"#,
                px - 3.0,
                px + 3.0,
                px - 3.0,
                px + 3.0,
                sy(y)
            )?;
        }
        svg += "</g>\n";
        legend.push((&l.label, color, 2.0));
    }
    if let Some(r) = &chart.reference {
        let pts: Vec<String> = r
            .points
            .iter()
            .map(|&(x, y, _)| format!("{:.1},{:.1}", sx(x), sy(y)))
            .collect();
        writeln!(
            svg,
            r##"<polyline fill="none" stroke="#000000" stroke-width="1" points="{}"/>"##,
            pts.join(" ")
        )?;
        legend.push((&r.label, "#000000", 1.0));
    }

    // Legend, lower right.
    let row_h = 20.0;
    let text_w = legend
        .iter()
        .map(|(l, _, _)| l.chars().count())
        .max()
        .unwrap_or(0) as f64
        * 6.6;
    let (box_w, box_h) = (text_w + 48.0, row_h * legend.len() as f64 + 12.0);
    let (bx, by) = (right - 12.0 - box_w, bottom - 12.0 - box_h);
    writeln!(
        svg,
        r##"<rect x="{bx:.1}" y="{by:.1}" width="{box_w:.1}" height="{box_h:.1}" fill="#FFFFFF" fill-opacity="0.85" stroke="#000000" stroke-width="1"/>"##
    )?;
    for (i, (label, color, width)) in legend.iter().enumerate() {
        let y = by + 16.0 + row_h * i as f64;
        writeln!(
            svg,
            r#"<line x1="{:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="{color}" stroke-width="{width}"/><text x="{:.1}" y="{:.1}" font-size="12">{}</text>"#,
            bx + 10.0,
            bx + 28.0,
            bx + 36.0,
            y + 4.0,
            escape(label)
        )?;
    }
    svg += "</svg>\n";
    Ok(svg)
}

/// Tick positions over an axis range, at a step of 1, 2 or 5 times a power of ten.
pub struct Ticks {
    /// The positions, increasing.
    pub values: Vec<f64>,
    /// Decimals shown in the labels.
    pub decimals: usize,
}

impl Ticks {
    /// The label of the tick at `v`.
    pub fn label(&self, v: f64) -> String {
        format!("{:.*}", self.decimals, v)
    }
}

/// About `target` ticks (at most) covering `[lo, hi]`, for a real-valued axis.
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> Ticks {
    let raw = (hi - lo) / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let decimals = (-step.log10().floor()).max(0.0) as usize;
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    Ticks {
        values: (first..=last).map(|i| i as f64 * step).collect(),
        decimals,
    }
}

/// About `target` ticks (at most) covering `[lo, hi]`, for an axis of whole numbers (the
/// number of agents): the step is 1, 2 or 5 times a power of ten but never below 1, so every
/// tick sits on an integer and its label has no decimals. A range holding no integer, or a
/// non-finite one, gets no ticks.
pub fn integer_ticks(lo: f64, hi: f64, target: usize) -> Ticks {
    let none = Ticks {
        values: Vec::new(),
        decimals: 0,
    };
    if !(lo.is_finite() && hi.is_finite()) || hi < lo || hi - lo > 1e15 {
        return none;
    }
    let raw = (hi - lo) / target.max(1) as f64;
    // The largest power of ten at most `raw` (1 when raw < 1), in integers so that the step
    // is exact.
    let mut mag: i64 = 1;
    while ((mag * 10) as f64) <= raw {
        mag *= 10;
    }
    let step = [1, 2, 5, 10]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s as f64 >= raw)
        .unwrap_or(10 * mag);
    let first = (lo / step as f64).ceil() as i64;
    let last = (hi / step as f64).floor() as i64;
    Ticks {
        values: (first..=last).map(|i| (i * step) as f64).collect(),
        decimals: 0,
    }
}

/// `text` with the characters XML reserves replaced by entities.
pub fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// A plain-text table of the figure for the terminal.
pub fn print_table(fig: &Figure) {
    use std::fmt::Write as _;
    let keys: Vec<&str> = fig.rows.first().map_or(Vec::new(), |r| {
        r.methods.iter().map(|(k, _)| k.as_str()).collect()
    });
    let mut out = cli::stdout();
    let mut line = format!("{:>6}", "agents");
    for k in &keys {
        let _ = write!(line, " {:>18}", k);
    }
    writeln!(out, "{line} {:>8}", "utopic");
    for r in &fig.rows {
        let mut line = format!("{:>6}", r.agents);
        for (_, st) in &r.methods {
            let _ = write!(line, " {:>11.3} ± {:<4.3}", st.mean, st.std);
        }
        writeln!(out, "{line} {:>8.3}", r.utopic);
    }
    writeln!(
        out,
        "wall time {:.1} s on {} threads; files in {}",
        fig.wall_seconds,
        fig.threads,
        fig.config.out.display()
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The integer ticks of `[lo, hi]` by brute force: the smallest step of the form
    /// {1, 2, 5}·10^k with step ≥ (hi − lo)/target, then every integer of the range it divides.
    fn brute_force(lo: f64, hi: f64, target: usize) -> Vec<i64> {
        let raw = (hi - lo) / target as f64;
        let step = (0..15)
            .flat_map(|k| [1, 2, 5].map(|m| m * 10i64.pow(k)))
            .find(|s| *s as f64 >= raw)
            .unwrap();
        (lo.ceil() as i64..=hi.floor() as i64)
            .filter(|i| i % step == 0)
            .collect()
    }

    #[test]
    fn integer_ticks_are_whole_numbers_matching_brute_force() {
        let ranges = [
            (2.5, 15.5),
            (2.5, 5.5),
            (4.5, 5.5),
            (1.5, 10.5),
            (5.5, 18.5),
            (0.5, 100.5),
            (-3.2, 7.9),
            (0.3, 0.7),
            (1.5, 1000.5),
        ];
        for (lo, hi) in ranges {
            for target in [3, 5, 10] {
                let ticks = integer_ticks(lo, hi, target);
                let want = brute_force(lo, hi, target);
                let got: Vec<i64> = ticks.values.iter().map(|v| *v as i64).collect();
                assert_eq!(got, want, "range [{lo}, {hi}], target {target}");
                for v in &ticks.values {
                    assert_eq!(v.fract(), 0.0);
                    assert_eq!(ticks.label(*v), format!("{}", *v as i64));
                }
                assert!(ticks.values.len() <= target + 1, "[{lo}, {hi}] {target}");
            }
        }
    }

    #[test]
    fn few_agents_get_integer_labels_where_value_ticks_would_not() {
        // `--sizes 3,5`: the agent axis spans [2.5, 5.5].
        let labels: Vec<String> = {
            let t = integer_ticks(2.5, 5.5, 10);
            t.values.iter().map(|v| t.label(*v)).collect()
        };
        assert_eq!(labels, ["3", "4", "5"]);
        let real = nice_ticks(2.5, 5.5, 10);
        assert!(real.values.iter().any(|v| v.fract() != 0.0));
        // The default star sizes keep the labels they had.
        let t = integer_ticks(2.5, 15.5, 10);
        let labels: Vec<String> = t.values.iter().map(|v| t.label(*v)).collect();
        assert_eq!(labels, ["4", "6", "8", "10", "12", "14"]);
    }

    #[test]
    fn degenerate_ranges_get_no_integer_ticks() {
        assert!(integer_ticks(f64::NAN, 3.0, 10).values.is_empty());
        assert!(integer_ticks(5.0, 3.0, 10).values.is_empty());
        assert!(integer_ticks(0.2, 0.8, 10).values.is_empty());
        assert_eq!(integer_ticks(3.0, 3.0, 10).values, [3.0]);
    }
}
