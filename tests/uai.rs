//! The UAI reader and writer: robustness on arbitrary input, write/parse round trips, table
//! permutation against hand-computed layouts, and the bundled example files against brute force.

mod common;

use common::assignments;

use coordinated_rl::uai::{UaiKind, UaiModel, parse_evidence, parse_evidence_bytes};
use coordinated_rl::{CoordinationGraph, Error, VarId};
use proptest::prelude::*;

/// Relative tolerance of a write/parse round trip (one exp and one ln of rounding).
const ROUND_TRIP_REL: f64 = 1e-12;

/// A model as the test writes it: cardinalities, and per function its scope as written with the
/// potentials over that scope, last variable fastest.
#[derive(Clone, Debug)]
struct Spec {
    kind: UaiKind,
    cards: Vec<usize>,
    functions: Vec<(Vec<usize>, Vec<f64>)>,
}

impl Spec {
    fn text(&self) -> String {
        let mut s = format!("{}\n{}\n", self.kind.keyword(), self.cards.len());
        s += &join(&self.cards);
        s += &format!("\n{}\n", self.functions.len());
        for (scope, _) in &self.functions {
            s += &format!("{} {}\n", scope.len(), join(scope));
        }
        for (_, table) in &self.functions {
            s += &format!("\n{}\n{}\n", table.len(), join(table));
        }
        s
    }
}

fn join<T: std::fmt::Display>(xs: &[T]) -> String {
    xs.iter()
        .map(|x| x.to_string())
        .collect::<Vec<_>>()
        .join(" ")
}

/// Flat index, in the written layout, of the full assignment `x` (last scope variable fastest).
fn written_index(scope: &[usize], cards: &[usize], x: &[usize]) -> usize {
    scope.iter().fold(0, |acc, &v| acc * cards[v] + x[v])
}

fn potential() -> impl Strategy<Value = f64> {
    prop_oneof![
        1 => Just(0.0),
        2 => 0.0..10.0f64,
        2 => (-40.0..40.0f64).prop_map(f64::exp),
        1 => (0u32..5).prop_map(f64::from),
    ]
}

fn spec() -> impl Strategy<Value = Spec> {
    (
        // Random tables are not CPTs: a BAYES header would (rightly) be refused by the BAYES
        // checks, which tests/reliability.rs covers.
        Just(UaiKind::Markov),
        proptest::collection::vec(1usize..=4, 1..=6),
    )
        .prop_flat_map(|(kind, cards)| {
            let n = cards.len();
            let scope = proptest::sample::subsequence((0..n).collect::<Vec<_>>(), 0..=n.min(3))
                .prop_shuffle();
            let cards2 = cards.clone();
            let function = scope.prop_flat_map(move |scope| {
                let size: usize = scope.iter().map(|&v| cards2[v]).product();
                (
                    Just(scope),
                    proptest::collection::vec(potential(), size..=size),
                )
            });
            (
                Just(kind),
                Just(cards),
                proptest::collection::vec(function, 0..=6),
            )
        })
        .prop_map(|(kind, cards, functions)| Spec {
            kind,
            cards,
            functions,
        })
}

/// Token-level edits of a valid file.
#[derive(Clone, Debug)]
enum Edit {
    Delete(usize),
    Duplicate(usize),
    Replace(usize, String),
}

fn edit() -> impl Strategy<Value = Edit> {
    let number = prop_oneof![
        (0u64..10).prop_map(|x| x.to_string()),
        any::<u64>().prop_map(|x| x.to_string()),
        any::<f64>().prop_map(|x| x.to_string()),
        Just("-1".to_string()),
        Just("4294967296".to_string()),
        Just("268435457".to_string()),
        Just("nan".to_string()),
        Just("MARKOV".to_string()),
    ];
    prop_oneof![
        any::<usize>().prop_map(Edit::Delete),
        any::<usize>().prop_map(Edit::Duplicate),
        (any::<usize>(), number).prop_map(|(i, s)| Edit::Replace(i, s)),
    ]
}

fn apply(text: &str, edits: &[Edit]) -> String {
    let mut tokens: Vec<String> = text.split_whitespace().map(String::from).collect();
    for e in edits {
        if tokens.is_empty() {
            break;
        }
        match e {
            Edit::Delete(i) => {
                tokens.remove(i % tokens.len());
            }
            Edit::Duplicate(i) => {
                let i = i % tokens.len();
                let t = tokens[i].clone();
                tokens.insert(i, t);
            }
            Edit::Replace(i, s) => {
                let i = i % tokens.len();
                tokens[i] = s.clone();
            }
        }
    }
    tokens.join("\n")
}

fn assert_close(a: f64, b: f64) {
    if a == f64::NEG_INFINITY || b == f64::NEG_INFINITY {
        assert_eq!(a, b);
    } else {
        assert!(
            (a - b).abs() <= ROUND_TRIP_REL * a.abs().max(b.abs()).max(1.0),
            "{a} vs {b}"
        );
    }
}

/// Checks that two models have the same kind, variables, written scopes and (up to the
/// round-trip tolerance) tables.
fn assert_same_model(a: &UaiModel, b: &UaiModel) {
    assert_eq!(a.kind(), b.kind());
    assert_eq!(a.cards(), b.cards());
    assert_eq!(a.factors().len(), b.factors().len());
    for (k, (fa, fb)) in a.factors().iter().zip(b.factors()).enumerate() {
        assert_eq!(a.written_scope(k), b.written_scope(k));
        assert_eq!(fa.scope(), fb.scope());
        for (&x, &y) in fa.values().iter().zip(fb.values()) {
            assert_close(x, y);
        }
    }
}

/// ln Σ_x exp Σ_k f_k(x) by enumeration.
fn brute_log_z(g: &CoordinationGraph) -> f64 {
    let terms: Vec<f64> = assignments(g.cards())
        .iter()
        .map(|x| g.eval(x).unwrap())
        .collect();
    coordinated_rl::factor::log_sum_exp(terms)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let _ = UaiModel::parse_bytes(&bytes);
        let _ = parse_evidence_bytes(&bytes, &[2, 3, 1]);
    }

    #[test]
    fn arbitrary_token_soup_never_panics(
        tokens in proptest::collection::vec(
            prop_oneof![
                Just("MARKOV".to_string()),
                Just("BAYES".to_string()),
                Just("\n".to_string()),
                (0usize..6).prop_map(|x| x.to_string()),
                any::<u32>().prop_map(|x| x.to_string()),
                any::<f64>().prop_map(|x| x.to_string()),
                "[ -~]{0,6}",
            ],
            0..60,
        )
    ) {
        let text = tokens.join(" ");
        if let Ok(m) = UaiModel::parse(&text) {
            assert_same_model(&m, &UaiModel::parse(&m.to_uai_string()).unwrap());
        }
        let _ = parse_evidence(&text, &[2, 3, 1]);
    }

    #[test]
    fn mutated_files_never_panic(s in spec(), edits in proptest::collection::vec(edit(), 1..4)) {
        let text = apply(&s.text(), &edits);
        match UaiModel::parse(&text) {
            Ok(m) => assert_same_model(&m, &UaiModel::parse(&m.to_uai_string()).unwrap()),
            Err(Error::Parse { line, .. }) => prop_assert!(line >= 1 && line <= text.lines().count().max(1)),
            Err(e) => prop_assert!(false, "not a parse error: {e}"),
        }
    }

    #[test]
    fn parse_reads_tables_in_written_layout(s in spec()) {
        let m = UaiModel::parse(&s.text()).unwrap();
        prop_assert_eq!(m.kind(), s.kind);
        prop_assert_eq!(m.cards(), &s.cards[..]);
        for (k, (scope, table)) in s.functions.iter().enumerate() {
            let written: Vec<VarId> = scope.iter().map(|&v| VarId::new(v)).collect();
            prop_assert_eq!(m.written_scope(k), Some(&written[..]));
            for x in assignments(&s.cards) {
                let want = table[written_index(scope, &s.cards, &x)].ln();
                prop_assert_eq!(m.factors()[k].eval(&x).unwrap(), want);
            }
        }
    }

    #[test]
    fn write_then_parse_reproduces_the_tables(s in spec()) {
        let m = UaiModel::parse(&s.text()).unwrap();
        let again = UaiModel::parse(&m.to_uai_string()).unwrap();
        assert_same_model(&m, &again);
        // A model built from a graph round-trips as well, and writes each scope in its
        // factor's declared order, which for a parsed model is the file's.
        let g = UaiModel::from_graph(m.kind(), m.graph()).unwrap();
        assert_same_model(&UaiModel::parse(&g.to_uai_string()).unwrap(), &g);
        for k in 0..m.factors().len() {
            prop_assert_eq!(g.written_scope(k), m.written_scope(k));
        }
    }

    /// A parsed model's factors are declared in file order: refilling a compiled plan with the
    /// file's tables (as logs, in file layout) reproduces the parsed values, whatever the scope
    /// order in the file.
    #[test]
    fn refill_takes_tables_in_file_layout(s in spec()) {
        use coordinated_rl::FactorId;
        use coordinated_rl::elimination::{EliminationPlan, PlanOptions};
        let m = UaiModel::parse(&s.text()).unwrap();
        let plan = EliminationPlan::new(m.graph(), &PlanOptions::default()).unwrap();
        let mut ws = plan.workspace();
        let before = plan.marginals(&mut ws, 1.0).unwrap();
        // Overwrite with zeros, then refill from the spec's tables in written order.
        for (k, (_, table)) in s.functions.iter().enumerate() {
            ws.set_factor_values(FactorId::new(k), &vec![0.0; table.len()]).unwrap();
        }
        for (k, (scope, table)) in s.functions.iter().enumerate() {
            let logs: Vec<f64> = table.iter().map(|x| x.ln()).collect();
            ws.set_factor_values(FactorId::new(k), &logs).unwrap();
            let written: Vec<VarId> = scope.iter().map(|&v| VarId::new(v)).collect();
            prop_assert_eq!(plan.factor_layout(FactorId::new(k)).unwrap().declared_scope(), &written[..]);
        }
        let fresh = plan.workspace();
        prop_assert_eq!(ws.sorted_factor_tables(), fresh.sorted_factor_tables());
        let after = plan.marginals(&mut ws, 1.0).unwrap();
        prop_assert_eq!(before.to_bits(), after.to_bits());
    }
}

#[test]
fn unsorted_scope_is_permuted_by_hand() {
    // Scope written (x2, x0, x1) with cards x0 = 2, x1 = 3, x2 = 2: the entry for
    // (x2, x0, x1) sits at (x2 * 2 + x0) * 3 + x1, and holds that index + 1.
    let text = "MARKOV\n3\n2 3 2\n1\n3 2 0 1\n12\n1 2 3\n4 5 6\n7 8 9\n10 11 12\n";
    let m = UaiModel::parse(text).unwrap();
    let f = &m.factors()[0];
    assert_eq!(f.scope(), &[VarId::new(0), VarId::new(1), VarId::new(2)]);
    assert_eq!(f.eval(&[0, 0, 0]).unwrap(), 1f64.ln());
    assert_eq!(f.eval(&[0, 0, 1]).unwrap(), 7f64.ln());
    assert_eq!(f.eval(&[1, 0, 0]).unwrap(), 4f64.ln());
    assert_eq!(f.eval(&[0, 2, 0]).unwrap(), 3f64.ln());
    assert_eq!(f.eval(&[1, 2, 1]).unwrap(), 12f64.ln());
    assert_eq!(f.eval(&[1, 1, 1]).unwrap(), 11f64.ln());
    for x2 in 0..2 {
        for x0 in 0..2 {
            for x1 in 0..3 {
                let want = ((x2 * 2 + x0) * 3 + x1 + 1) as f64;
                assert_eq!(f.eval(&[x0, x1, x2]).unwrap(), want.ln());
            }
        }
    }
    // The writer keeps the written order and layout.
    let out = m.to_uai_string();
    assert!(out.contains("3 2 0 1\n"), "{out}");
    assert!(out.contains("12\n1 2 3\n4 5 6\n7 8 9\n10 11 12\n"), "{out}");
}

fn example(name: &str) -> String {
    let path = format!("{}/examples/data/{name}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

#[test]
fn bundled_grid_parses() {
    let m = UaiModel::parse(&example("grid3x3.uai")).unwrap();
    assert_eq!(m.kind(), UaiKind::Markov);
    assert_eq!(m.cards(), &[2; 9]);
    assert_eq!(m.factors().len(), 21);
    // Edge (6, 3) is written with x6 outer: entry (x6 = 1, x3 = 0) is 0.4.
    let f = &m.factors()[9 + 7];
    assert_eq!(
        m.written_scope(16),
        Some(&[VarId::new(6), VarId::new(3)][..])
    );
    let mut x = [0; 9];
    x[6] = 1;
    assert_eq!(f.eval(&x).unwrap(), 0.4f64.ln());
    assert!(brute_log_z(m.graph()).is_finite());
}

#[test]
fn bundled_asia_is_normalised_and_conditions_like_brute_force() {
    let m = UaiModel::parse(&example("asia.uai")).unwrap();
    assert_eq!(m.kind(), UaiKind::Bayes);
    assert_eq!(m.num_vars(), 8);
    assert!(brute_log_z(m.graph()).abs() < 1e-12);
    // The deterministic OR node: P(either = 1 | lung = 0, tub = 0) = 0.
    assert_eq!(
        m.factors()[5].eval(&[0, 0, 0, 0, 0, 1, 0, 0]).unwrap(),
        f64::NEG_INFINITY
    );

    let evidence = parse_evidence(&example("asia.evid"), m.cards()).unwrap();
    assert_eq!(
        evidence,
        vec![(VarId::new(0), 1), (VarId::new(6), 1), (VarId::new(7), 1)]
    );
    let c = m.condition(&evidence).unwrap();
    assert_eq!(c.graph().cards(), &[1, 2, 2, 2, 2, 2, 1, 1]);
    // ln P(e) by summing the full joint over the assignments that agree with the evidence.
    let consistent: Vec<f64> = assignments(m.cards())
        .iter()
        .filter(|x| evidence.iter().all(|&(v, val)| x[v.index()] == val))
        .map(|x| m.graph().eval(x).unwrap())
        .collect();
    let want = coordinated_rl::factor::log_sum_exp(consistent);
    assert!((brute_log_z(c.graph()) - want).abs() < 1e-12);
    // Every conditioned assignment maps back to a consistent original one with the same value.
    for x in assignments(c.graph().cards()) {
        let orig = c.original_assignment(&x).unwrap();
        assert_eq!(c.graph().eval(&x).unwrap(), m.graph().eval(&orig).unwrap());
    }
    // The writer round-trips the example exactly enough.
    assert_same_model(&m, &UaiModel::parse(&m.to_uai_string()).unwrap());
}
