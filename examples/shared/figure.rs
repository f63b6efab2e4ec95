//! The experiment behind the papers' SysAdmin figures, shared by the `star` and `ring_of_rings`
//! examples: for every network size and every method, the spec's protocol repeated over
//! independent sample sets, written as CSV, JSON and an SVG plot.
//!
//! Every stochastic step draws from its own stream `derive_seed(seed, id)` where `id` encodes
//! (size, sample set, method, purpose), so results are identical whatever the thread count.

use std::fs;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use clap::Args;
use coordinated_rl::elimination::PlanOptions;
use coordinated_rl::env::sysadmin::sysadmin_state_basis;
use coordinated_rl::env::sysadmin::{SysAdminBasis, sysadmin_basis};
use coordinated_rl::eval::{
    EvalConfig, collect_protocol_samples, derive_seed, evaluate_with_seed, stream_rng,
};
use coordinated_rl::learn::baselines::{DistributedConfig, DistributedScheme, train_distributed};
use coordinated_rl::learn::lspi::{LspiConfig, lspi};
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

/// Value per agent of one (size, set, method) task.
fn task(
    sys: &SysAdmin,
    size: usize,
    set: usize,
    method: Method,
    args: &FigureArgs,
    lp_q: Option<&LinearQFunction>,
) -> Result<f64, coordinated_rl::Error> {
    let id = |purpose: u64| {
        let m = Method::ALL.iter().position(|&x| x == method).unwrap() as u64;
        derive_seed(
            args.seed,
            (((size as u64) * 1000 + set as u64) * 16 + m) * 4 + purpose,
        )
    };
    let eval = EvalConfig {
        runs: args.runs,
        horizon: args.horizon,
        ..Default::default()
    };
    let mdp_q = |kind| -> Result<f64, coordinated_rl::Error> {
        let mdp = sys.to_factored_mdp()?;
        let basis = sysadmin_basis(sys, &mdp, kind)?;
        let mut q = LinearQFunction::new(basis, &PlanOptions::default())?;
        // The sample set depends on (size, set) only: both bases learn from the same data.
        let data =
            collect_protocol_samples(sys, &mut stream_rng(args.seed, (size * 1000 + set) as u64))?;
        lspi(&mut q, &data, &LspiConfig::default())?;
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
                &DistributedConfig::default(),
                &mut stream_rng(id(0), 0),
            )?;
            Ok(evaluate_with_seed(sys, &report.policy, &eval, id(1))?.mean)
        }
        Method::Lp => {
            let q = lp_q.expect("LP solved for this size").clone();
            Ok(evaluate_with_seed(sys, &GreedyPolicy::new(q), &eval, id(1))?.mean)
        }
        Method::RebootWhenDead => {
            Ok(evaluate_with_seed(sys, &SysAdminPolicy::RebootWhenDead, &eval, id(1))?.mean)
        }
    }
}

/// Writes `contents` to `path` atomically: a temporary file in the same folder, then a rename.
pub fn write_atomic(path: &Path, contents: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or("out")
    ));
    {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(contents)?;
        f.sync_all()?;
    }
    fs::rename(&tmp, path)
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
            eprint!(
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
            eprint!("\r\x1b[2K");
        }
    }
}

/// Runs the figure over `instances` (agents on the x-axis, network) and writes its files.
pub fn run(
    name: &str,
    instances: Vec<(usize, Topology)>,
    args: &FigureArgs,
) -> Result<Figure, Box<dyn std::error::Error>> {
    if args.sets == 0 || args.runs == 0 || args.horizon == 0 {
        return Err("--sets, --runs and --horizon must be at least 1".into());
    }
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    let start = Instant::now();
    let methods: Vec<Method> = Method::ALL
        .iter()
        .copied()
        .filter(|m| !(args.no_lp && *m == Method::Lp))
        .collect();
    let systems: Vec<SysAdmin> = instances
        .iter()
        .map(|(_, t)| SysAdmin::new(t.clone(), SysAdminParams::default()))
        .collect::<Result<_, _>>()?;

    // The model-based LP line: one solve per size (deterministic), shared by all sets.
    let lp_qs: Vec<Option<LinearQFunction>> = pool.install(|| {
        systems
            .par_iter()
            .map(
                |sys| -> Result<Option<LinearQFunction>, coordinated_rl::Error> {
                    if args.no_lp {
                        return Ok(None);
                    }
                    let mdp = sys.to_factored_mdp()?;
                    let basis = sysadmin_state_basis(sys, &mdp, SysAdminBasis::Single)?;
                    let sol = FactoredLp::new(&mdp, &basis, &LpConfig::default())?.solve()?;
                    Ok(Some(lp_q_function(
                        &mdp,
                        &basis,
                        &sol.weights,
                        &PlanOptions::default(),
                    )?))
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
        lspi: LspiConfig::default(),
        distributed: DistributedConfig::default(),
        lp: LpConfig::default(),
        rows,
        wall_seconds: start.elapsed().as_secs_f64(),
        threads,
    };
    write_outputs(&figure, &methods, &args.out)?;
    Ok(figure)
}

fn write_outputs(
    fig: &Figure,
    methods: &[Method],
    out: &Path,
) -> Result<(), Box<dyn std::error::Error>> {
    fs::create_dir_all(out)?;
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
    write_atomic(&out.join(format!("{}.csv", fig.name)), csv.as_bytes())?;
    write_atomic(
        &out.join(format!("{}.json", fig.name)),
        serde_json::to_string_pretty(fig)?.as_bytes(),
    )?;
    let svg = plot(fig, methods)?;
    write_atomic(&out.join(format!("{}.svg", fig.name)), svg.as_bytes())?;
    Ok(())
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
    let x_ticks = nice_ticks(x0, x1, 10);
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
struct Ticks {
    values: Vec<f64>,
    decimals: usize,
}

impl Ticks {
    fn label(&self, v: f64) -> String {
        format!("{:.*}", self.decimals, v)
    }
}

/// About `target` ticks (at most) covering `[lo, hi]`.
fn nice_ticks(lo: f64, hi: f64, target: usize) -> Ticks {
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

/// `text` with the characters XML reserves replaced by entities.
fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// A plain-text table of the figure for the terminal.
pub fn print_table(fig: &Figure) {
    let keys: Vec<&str> = fig.rows[0]
        .methods
        .iter()
        .map(|(k, _)| k.as_str())
        .collect();
    print!("{:>6}", "agents");
    for k in &keys {
        print!(" {:>18}", k);
    }
    println!(" {:>8}", "utopic");
    for r in &fig.rows {
        print!("{:>6}", r.agents);
        for (_, st) in &r.methods {
            print!(" {:>11.3} ± {:<4.3}", st.mean, st.std);
        }
        println!(" {:>8.3}", r.utopic);
    }
    println!(
        "wall time {:.1} s on {} threads; files in {}",
        fig.wall_seconds,
        fig.threads,
        fig.config.out.display()
    );
}
