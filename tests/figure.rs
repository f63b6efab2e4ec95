//! The figure pipeline end to end on a reduced configuration (2 sizes, 2 sample sets): the
//! output files exist and parse, and LSPI beats the uniformly random policy.

#[path = "../examples/shared/figure.rs"]
#[allow(dead_code)]
mod figure;

use coordinated_rl::eval::{EvalConfig, evaluate_with_seed};
use coordinated_rl::{SysAdmin, SysAdminParams, SysAdminPolicy, Topology};

#[test]
fn reduced_star_figure() {
    let out = std::env::temp_dir().join(format!("crl-figure-{}", std::process::id()));
    let args = figure::FigureArgs {
        sets: 2,
        runs: 20,
        horizon: 100,
        seed: 7,
        threads: Some(2),
        out: out.clone(),
        no_lp: false,
        memory_cap: coordinated_rl::memory::MemoryCap::DEFAULT,
    };
    let instances = vec![(3, Topology::Star { n: 3 }), (5, Topology::Star { n: 5 })];
    let fig = figure::run("star", instances, &args).unwrap();

    let csv = std::fs::read_to_string(out.join("star.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], "agents,topology,method,mean,std,min,max,sets");
    assert_eq!(lines.len(), 1 + 2 * 7, "6 methods + utopic per size");
    for l in &lines[1..] {
        let cols: Vec<&str> = l.split(',').collect();
        assert_eq!(cols.len(), 8);
        for c in &cols[3..7] {
            c.parse::<f64>().unwrap();
        }
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("star.json")).unwrap()).unwrap();
    assert_eq!(json["config"]["sets"], 2);
    assert_eq!(json["rows"].as_array().unwrap().len(), 2);
    let svg = std::fs::read_to_string(out.join("star.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("LSPI (pair basis)"));

    for row in &fig.rows {
        let sys =
            SysAdmin::new(Topology::Star { n: row.agents }, SysAdminParams::default()).unwrap();
        let random = evaluate_with_seed(
            &sys,
            &SysAdminPolicy::UniformRandom,
            &EvalConfig::default(),
            1,
        )
        .unwrap()
        .mean;
        for (key, st) in &row.methods {
            if key.starts_with("lspi") {
                assert!(
                    st.mean > random + 1.0,
                    "{key} {} vs random {random}",
                    st.mean
                );
            }
            assert!(st.mean < row.utopic + 0.1, "{key} above utopic");
        }
    }
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn figure_values_do_not_depend_on_the_thread_count() {
    let run = |threads| {
        let out =
            std::env::temp_dir().join(format!("crl-figure-t{threads}-{}", std::process::id()));
        let args = figure::FigureArgs {
            sets: 2,
            runs: 5,
            horizon: 30,
            seed: 3,
            threads: Some(threads),
            out: out.clone(),
            no_lp: false,
            memory_cap: coordinated_rl::memory::MemoryCap::DEFAULT,
        };
        let fig = figure::run("star", vec![(4, Topology::Star { n: 4 })], &args).unwrap();
        std::fs::remove_dir_all(&out).ok();
        fig.rows[0]
            .methods
            .iter()
            .flat_map(|(_, st)| st.values.clone())
            .map(f64::to_bits)
            .collect::<Vec<_>>()
    };
    assert_eq!(run(1), run(2));
}
