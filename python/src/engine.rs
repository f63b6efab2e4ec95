//! The elimination engine from Python: coordination graphs from numpy tables, a compiled plan
//! that is refilled from numpy and queried (max, ln Z, marginals, samples), single and batched.
//!
//! # Table layouts
//! A factor's table is given row-major over its scope *in the order the scope was declared*
//! (last variable fastest), whatever order the engine stores it in. Tables are passed either as
//! a list with one array per factor (shape = the scope's cardinalities, or flat), or packed:
//! one array holding every factor's table in factor order (`total_entries` numbers). Batched
//! calls take the same with a leading batch axis.

use coordinated_rl::elimination::{
    BatchWorkspace, EliminationPlan as RsPlan, MaxPlus, MaxPlusOptions, OrderHeuristic,
    PlanOptions, Workspace,
};
use coordinated_rl::eval::stream_rng;
use coordinated_rl::memory::MemoryEstimate;
use coordinated_rl::uai::{UaiKind, UaiModel};
use coordinated_rl::{CoordinationGraph as RsGraph, Factor, FactorId, MemoryCap, VarId};
use numpy::ndarray::Array2;
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::{PyList, PyTuple};

use crate::arrays::f64_array;
use crate::errors::{IntoPyResult, exclusive, shared, value_error};

/// The layout facts every refill needs, precomputed once per plan.
#[derive(Clone, Debug)]
pub(crate) struct Layout {
    /// Per factor: its declared scope (variable indices).
    scopes: Vec<Vec<usize>>,
    /// Per factor: the cardinalities of its declared scope.
    fcards: Vec<Vec<usize>>,
    /// Per factor: start of its table in the packed layout (= in the stored layout).
    offsets: Vec<usize>,
    /// Per factor: number of entries.
    sizes: Vec<usize>,
    /// Packed declared entry → stored entry (absolute).
    perm: Vec<usize>,
    /// Σ sizes.
    total: usize,
    /// Cardinality of every variable.
    cards: Vec<usize>,
}

impl Layout {
    fn of_plan(plan: &RsPlan, cards: &[usize]) -> coordinated_rl::Result<Self> {
        let nf = plan.num_factors();
        let mut l = Layout {
            scopes: Vec::with_capacity(nf),
            fcards: Vec::with_capacity(nf),
            offsets: Vec::with_capacity(nf),
            sizes: Vec::with_capacity(nf),
            perm: Vec::new(),
            total: 0,
            cards: cards.to_vec(),
        };
        for k in 0..nf {
            let fl = plan.factor_layout(FactorId::new(k))?;
            l.scopes
                .push(fl.declared_scope().iter().map(|v| v.index()).collect());
            l.fcards.push(fl.declared_cards().to_vec());
            l.offsets.push(fl.offset());
            l.sizes.push(fl.num_entries());
            for i in 0..fl.num_entries() {
                // `stored_index` is `Some` for every declared entry below `num_entries`.
                l.perm.push(fl.offset() + fl.stored_index(i).unwrap_or(i));
            }
        }
        l.total = l.perm.len();
        Ok(l)
    }
}

/// Tables as parsed from Python: one packed array or one array per factor, with the batch size
/// (`None` for a single instance).
struct Parsed<'py> {
    arrays: Vec<PyReadonlyArrayDyn<'py, f64>>,
    packed: bool,
    batch: Option<usize>,
}

/// Borrowed views of [`Parsed`], sendable into a GIL-free section.
pub(crate) struct View<'a> {
    slices: Vec<&'a [f64]>,
    packed: bool,
    batched: bool,
}

impl View<'_> {
    /// Declared-order table of factor `k` in instance `b`.
    fn factor(&self, l: &Layout, k: usize, b: usize) -> &[f64] {
        if self.packed {
            let start = b * l.total + l.offsets[k];
            &self.slices[0][start..start + l.sizes[k]]
        } else {
            let start = b * l.sizes[k];
            &self.slices[k][start..start + l.sizes[k]]
        }
    }

    /// Instance `b` scattered into the stored layout `out` (length `total`), checking that
    /// every entry is finite or −∞.
    pub(crate) fn scatter(&self, l: &Layout, b: usize, out: &mut [f64]) -> PyResult<()> {
        for k in 0..l.sizes.len() {
            let src = self.factor(l, k, b);
            let map = &l.perm[l.offsets[k]..l.offsets[k] + l.sizes[k]];
            for (i, (&x, &j)) in src.iter().zip(map).enumerate() {
                if x.is_nan() || x == f64::INFINITY {
                    return Err(value_error(format!(
                        "{}factor {k}, entry {i} is {x} (entries must be finite or -inf)",
                        if self.batched {
                            format!("instance {b}, ")
                        } else {
                            String::new()
                        }
                    )));
                }
                out[j] = x;
            }
        }
        Ok(())
    }
}

/// A shape as Python prints it: `(2, 3)`, `(4,)`, `()`.
fn shape_str(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => format!("{shape:?}").replace('[', "(").replace(']', ")"),
    }
}

impl<'py> Parsed<'py> {
    fn parse(py: Python<'py>, ob: &Bound<'py, PyAny>, l: &Layout, batched: bool) -> PyResult<Self> {
        let lead = usize::from(batched);
        if ob.is_instance_of::<PyList>() || ob.is_instance_of::<PyTuple>() {
            let n: usize = ob.len()?;
            if n != l.sizes.len() {
                return Err(value_error(format!(
                    "tables: got {n} tables, the graph has {} factors",
                    l.sizes.len()
                )));
            }
            let mut arrays = Vec::with_capacity(n);
            let mut batch: Option<usize> = None;
            for k in 0..n {
                let a = f64_array(py, &ob.get_item(k)?, &format!("table of factor {k}"))?;
                let shape = a.shape().to_vec();
                if batched {
                    let Some(&b) = shape.first() else {
                        return Err(value_error(format!(
                            "table of factor {k}: a batched table needs a leading batch axis, got shape ()"
                        )));
                    };
                    match batch {
                        None => batch = Some(b),
                        Some(b0) if b0 != b => {
                            return Err(value_error(format!(
                                "mismatched batch sizes: factor 0's table has {b0} instances, factor {k}'s has {b}"
                            )));
                        }
                        _ => {}
                    }
                }
                let rest = &shape[lead..];
                let ok = rest == l.fcards[k].as_slice() || rest == [l.sizes[k]];
                if !ok {
                    let lead_str = if batched { "B, " } else { "" };
                    let cards_str = l.fcards[k]
                        .iter()
                        .map(|c| c.to_string())
                        .collect::<Vec<_>>()
                        .join(", ");
                    return Err(value_error(format!(
                        "table of factor {k} (scope {:?}) has shape {}; expected ({lead_str}{cards_str}) or ({lead_str}{})",
                        l.scopes[k],
                        shape_str(&shape),
                        l.sizes[k],
                    )));
                }
                arrays.push(a);
            }
            Ok(Parsed {
                arrays,
                packed: false,
                batch,
            })
        } else {
            let a = f64_array(py, ob, "tables")?;
            let shape = a.shape().to_vec();
            let ok = if batched {
                shape.len() == 2 && shape[1] == l.total
            } else {
                shape == [l.total]
            };
            if !ok {
                return Err(value_error(format!(
                    "packed tables have shape {}; expected {} (every factor's table in factor order)",
                    shape_str(&shape),
                    if batched {
                        format!("(B, {})", l.total)
                    } else {
                        format!("({},)", l.total)
                    }
                )));
            }
            let batch = batched.then(|| shape[0]);
            Ok(Parsed {
                arrays: vec![a],
                packed: true,
                batch,
            })
        }
    }

    fn view(&self) -> PyResult<View<'_>> {
        let slices = self
            .arrays
            .iter()
            .map(|a| a.as_slice().map_err(|e| value_error(e.to_string())))
            .collect::<PyResult<Vec<_>>>()?;
        Ok(View {
            slices,
            packed: self.packed,
            batched: self.batch.is_some(),
        })
    }

    fn batch_size(&self) -> PyResult<usize> {
        match self.batch {
            Some(0) | None => Err(value_error(
                "a batch holds at least one instance (got B = 0)",
            )),
            Some(b) => Ok(b),
        }
    }
}

fn heuristic(name: &str) -> PyResult<OrderHeuristic> {
    name.parse::<OrderHeuristic>().py()
}

/// A coordination graph: variables with cardinalities and factors (local functions over
/// scopes) whose sum is the objective.
///
/// `CoordinationGraph(cards, scopes, tables=None)`: `cards[v]` is variable v's number of
/// values, `scopes[k]` the variables of factor k in declared order, and `tables` the factors'
/// values (one array per factor shaped like its scope's cardinalities, or flat; or one packed
/// array) in declared order; zeros when omitted. Entries must be finite or -inf.
#[pyclass(module = "coordinated_rl._core", frozen)]
pub struct CoordinationGraph {
    graph: RsGraph,
    scopes: Vec<Vec<usize>>,
}

#[pymethods]
impl CoordinationGraph {
    #[new]
    #[pyo3(signature = (cards, scopes, tables=None, memory_cap_bytes=None))]
    fn new(
        py: Python<'_>,
        cards: Vec<usize>,
        scopes: Vec<Vec<usize>>,
        tables: Option<&Bound<'_, PyAny>>,
        memory_cap_bytes: Option<u64>,
    ) -> PyResult<Self> {
        let cap = match memory_cap_bytes {
            Some(b) => MemoryCap::from_bytes(b).py()?,
            None => MemoryCap::DEFAULT,
        };
        let mut fcards = Vec::with_capacity(scopes.len());
        let mut sizes = Vec::with_capacity(scopes.len());
        for (k, s) in scopes.iter().enumerate() {
            let mut c = Vec::with_capacity(s.len());
            let mut size: usize = 1;
            for &v in s {
                let Some(&cv) = cards.get(v) else {
                    return Err(value_error(format!(
                        "factor {k} uses variable {v}, but the graph has only {} variables",
                        cards.len()
                    )));
                };
                size = size
                    .checked_mul(cv)
                    .ok_or_else(|| value_error(format!("factor {k}: its table size overflows")))?;
                c.push(cv);
            }
            fcards.push(c);
            sizes.push(size);
        }
        let mut offsets = Vec::with_capacity(sizes.len());
        let mut total = 0usize;
        for &s in &sizes {
            offsets.push(total);
            total = total
                .checked_add(s)
                .ok_or_else(|| value_error("the tables' total size overflows"))?;
        }
        // Checked before anything of that size is allocated: the construction's permutation,
        // the packed values, the factors' copies of them, and the sorted copy a factor whose
        // scope is not sorted makes of its table.
        let largest = sizes.iter().copied().max().unwrap_or(0);
        let mut need = MemoryEstimate::new("coordination graph tables");
        need.add_u128::<usize>(total as u128)
            .add_u128::<f64>(2 * total as u128)
            .add::<f64>(largest);
        cap.check(&need).py()?;
        // Declared order = packed order for construction (no plan yet).
        let layout = Layout {
            scopes: scopes.clone(),
            fcards: fcards.clone(),
            offsets,
            sizes: sizes.clone(),
            perm: (0..total).collect(),
            total,
            cards: cards.clone(),
        };
        let mut values = vec![0.0; total];
        if let Some(t) = tables {
            let parsed = Parsed::parse(py, t, &layout, false)?;
            parsed.view()?.scatter(&layout, 0, &mut values)?;
        }
        let factors = scopes
            .iter()
            .enumerate()
            .map(|(k, s)| {
                let start = layout.offsets[k];
                Factor::new(
                    s.iter().map(|&v| VarId::new(v)).collect(),
                    fcards[k].clone(),
                    values[start..start + sizes[k]].to_vec(),
                )
                .map_err(|e| value_error(format!("factor {k}: {e}")))
            })
            .collect::<PyResult<Vec<_>>>()?;
        let graph = RsGraph::new(cards, factors).py()?;
        Ok(CoordinationGraph { graph, scopes })
    }

    /// Number of variables.
    #[getter]
    fn num_vars(&self) -> usize {
        self.graph.num_vars()
    }

    /// Number of factors.
    #[getter]
    fn num_factors(&self) -> usize {
        self.graph.num_factors()
    }

    /// Cardinality of every variable.
    #[getter]
    fn cards(&self) -> Vec<usize> {
        self.graph.cards().to_vec()
    }

    /// Every factor's scope, in declared order.
    #[getter]
    fn scopes(&self) -> Vec<Vec<usize>> {
        self.scopes.clone()
    }

    /// Σ_k f_k(x) for a full assignment `x` (one value per variable).
    fn eval(&self, assignment: &Bound<'_, PyAny>) -> PyResult<f64> {
        let x = crate::arrays::usize_vec(assignment, "assignment")?;
        self.graph.eval(&x).py()
    }

    /// Compiles the elimination plan (order, intermediate scopes, index maps) once; the plan
    /// holds its own workspaces and starts with this graph's values.
    ///
    /// `heuristic`: "min-fill" (default), "min-degree" or "weighted-min-fill"; `order`: a
    /// permutation of the variables overriding the heuristic; `max_entries`: cap on the
    /// combined-table entries (refused before allocating); `memory_cap_bytes`: cap on the
    /// predicted memory of the plan's workspace (checked here, `MemoryError` above it) and of
    /// the batched workspaces (default 4 GiB).
    #[pyo3(signature = (heuristic="min-fill", order=None, max_entries=None, memory_cap_bytes=None))]
    fn compile(
        &self,
        py: Python<'_>,
        heuristic: &str,
        order: Option<Vec<usize>>,
        max_entries: Option<u64>,
        memory_cap_bytes: Option<u64>,
    ) -> PyResult<EliminationPlan> {
        let mut options = PlanOptions {
            heuristic: self::heuristic(heuristic)?,
            order: order.map(|o| o.into_iter().map(VarId::new).collect()),
            ..PlanOptions::default()
        };
        if let Some(m) = max_entries {
            options.max_entries = m;
        }
        let cap = match memory_cap_bytes {
            Some(b) => MemoryCap::from_bytes(b).py()?,
            None => MemoryCap::DEFAULT,
        };
        let graph = &self.graph;
        let plan = py.detach(|| RsPlan::new(graph, &options)).py()?;
        // The single workspace (with the buffers its passes allocate later), the scratch copy
        // of the tables and the layout's map, checked before they are allocated (the plan's own
        // index maps were bounded by `max_entries`).
        let mut need = plan.workspace_estimate();
        let entries: u128 = graph
            .factors()
            .iter()
            .map(|f| f.num_entries() as u128)
            .sum();
        need.add_u128::<f64>(entries).add_u128::<usize>(entries);
        cap.check(&need).py()?;
        let layout = Layout::of_plan(&plan, graph.cards()).py()?;
        let ws = plan.workspace();
        Ok(EliminationPlan {
            scratch: vec![0.0; layout.total],
            plan,
            ws,
            loop_ws: None,
            batch: None,
            layout,
            cap,
            max_entries: options.max_entries,
        })
    }

    /// Max-plus (max-product message passing on the factor graph): an approximate argmax with
    /// its exact value Σ_k f_k(x), a lower bound on the optimum (exact on trees when the
    /// messages converge). Returns `(value, assignment, iterations, converged)`; the factors
    /// are updated in order, `damping` in [0, 1). The GIL is released while it runs.
    #[pyo3(signature = (max_iterations=200, damping=0.5, tolerance=1e-9, memory_cap_bytes=None))]
    fn max_plus<'py>(
        &self,
        py: Python<'py>,
        max_iterations: usize,
        damping: f64,
        tolerance: f64,
        memory_cap_bytes: Option<u64>,
    ) -> PyResult<(f64, Bound<'py, PyArray1<i64>>, usize, bool)> {
        let options = MaxPlusOptions {
            max_iterations,
            damping,
            tolerance,
            memory_cap: match memory_cap_bytes {
                Some(b) => MemoryCap::from_bytes(b).py()?,
                None => MemoryCap::DEFAULT,
            },
            ..MaxPlusOptions::default()
        };
        let graph = &self.graph;
        let r = py
            .detach(|| -> coordinated_rl::Result<_> { Ok(MaxPlus::new(graph, &options)?.solve()) })
            .py()?;
        let x: Vec<i64> = r.assignment.iter().map(|&v| v as i64).collect();
        Ok((r.value, x.into_pyarray(py), r.iterations, r.converged))
    }

    /// Reads a model in the UAI inference-competition format (`MARKOV` or `BAYES`; the text of
    /// the file): the graph of its log-potentials (a 0 entry is −∞), factors in file order, each
    /// over its scope as written. Malformed files raise `ValueError` naming the line.
    #[staticmethod]
    fn from_uai(text: &str) -> PyResult<Self> {
        let model = UaiModel::parse(text).py()?;
        let scopes = (0..model.factors().len())
            .map(|k| {
                model
                    .written_scope(k)
                    .map(|s| s.iter().map(|v| v.index()).collect())
                    .ok_or_else(|| value_error(format!("UAI model: function {k} has no scope")))
            })
            .collect::<PyResult<Vec<Vec<usize>>>>()?;
        Ok(CoordinationGraph {
            graph: model.to_graph(),
            scopes,
        })
    }

    /// The graph as a UAI `MARKOV` file (potentials exp(f), each factor over its declared
    /// scope); `from_uai` reads it back.
    fn to_uai(&self) -> PyResult<String> {
        Ok(UaiModel::from_graph(UaiKind::Markov, &self.graph)
            .py()?
            .to_uai_string())
    }

    fn __repr__(&self) -> String {
        format!(
            "CoordinationGraph(num_vars={}, num_factors={})",
            self.graph.num_vars(),
            self.graph.num_factors()
        )
    }
}

/// A compiled elimination plan with its workspaces: refill the tables (declared scope order)
/// and query max + argmax, ln Z, marginals and samples, for one instance or for a batch.
/// Every query releases the GIL while it computes.
#[pyclass(module = "coordinated_rl._core")]
pub struct EliminationPlan {
    plan: RsPlan,
    /// The single-instance workspace (the tables set by `set_tables`).
    ws: Workspace,
    /// A second single workspace for batched passes run as loops of single passes.
    loop_ws: Option<Workspace>,
    batch: Option<BatchWorkspace>,
    layout: Layout,
    scratch: Vec<f64>,
    cap: MemoryCap,
    /// The compile's cap on combined-table entries (kept for pickling).
    max_entries: u64,
}

impl EliminationPlan {
    fn refill_single(&mut self, py: Python<'_>, tables: &Bound<'_, PyAny>) -> PyResult<()> {
        let parsed = Parsed::parse(py, tables, &self.layout, false)?;
        let view = parsed.view()?;
        let (layout, scratch, ws) = (&self.layout, &mut self.scratch, &mut self.ws);
        py.detach(|| {
            view.scatter(layout, 0, scratch)?;
            ws.sorted_factor_tables_mut().copy_from_slice(scratch);
            Ok(())
        })
    }

    /// Whether the plan has no message entries (no variable, or nothing to combine): the
    /// engine's batched passes need some, so such plans run their batches as single passes.
    fn without_messages(&self) -> bool {
        self.layout.total == 0 || self.plan.message_entries() == 0
    }

    /// The batch workspace for `b` instances (rebuilt when B changes), filled with instance i's
    /// tables from `view` for every i (through `scratch`, the stored layout).
    fn filled_batch<'s>(
        plan: &RsPlan,
        slot: &'s mut Option<BatchWorkspace>,
        b: usize,
        cap: MemoryCap,
        view: &View<'_>,
        layout: &Layout,
        scratch: &mut [f64],
    ) -> PyResult<&'s mut BatchWorkspace> {
        if slot.as_ref().map(BatchWorkspace::batch_size) != Some(b) {
            *slot = None;
            *slot = Some(plan.batch_workspace(b, cap).py()?);
        }
        let Some(bws) = slot.as_mut() else {
            return Err(value_error("no batch workspace"));
        };
        for i in 0..b {
            view.scatter(layout, i, scratch)?;
            bws.set_sorted_tables(i, scratch).py()?;
        }
        Ok(bws)
    }

    /// `flat` (instance-major, `n` per instance) as a `(rows, n)` int64 array.
    fn assignments_array<'py>(
        py: Python<'py>,
        rows: usize,
        n: usize,
        flat: Vec<i64>,
    ) -> PyResult<Bound<'py, PyArray2<i64>>> {
        Ok(Array2::from_shape_vec((rows, n), flat)
            .map_err(|e| value_error(e.to_string()))?
            .into_pyarray(py))
    }
}

/// `(maxima (B,), assignments (B, n))`.
type MaxBatchOut<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<i64>>);
/// `(ln Z, variable marginals, factor marginals)`.
type MarginalsOut<'py> = (f64, Vec<Bound<'py, PyArray1<f64>>>, Vec<Bound<'py, PyAny>>);
/// `(ln Z (B,), variable marginals (B, card), factor marginals (B, *cards))`.
type MarginalsBatchOut<'py> = (
    Bound<'py, PyArray1<f64>>,
    Vec<Bound<'py, PyArray2<f64>>>,
    Vec<Bound<'py, PyAny>>,
);

/// Batched marginals as B single-instance passes (GIL released by the caller), for plans
/// without messages; the others take the engine's batched pass.
#[allow(clippy::too_many_arguments)]
fn marginals_looped(
    plan: &RsPlan,
    ws: &mut Workspace,
    layout: &Layout,
    view: &View<'_>,
    batch: usize,
    beta: f64,
    ln_z: &mut [f64],
    var_out: &mut [Vec<f64>],
    fac_out: &mut [Vec<f64>],
) -> PyResult<()> {
    for b in 0..batch {
        view.scatter(layout, b, ws.sorted_factor_tables_mut())?;
        ln_z[b] = plan.marginals(ws, beta).py()?;
        for (v, out) in var_out.iter_mut().enumerate() {
            let c = layout.cards[v];
            out[b * c..(b + 1) * c].copy_from_slice(ws.var_marginal(VarId::new(v)));
        }
        for (k, out) in fac_out.iter_mut().enumerate() {
            let s = layout.sizes[k];
            ws.copy_factor_marginal(FactorId::new(k), &mut out[b * s..(b + 1) * s])
                .py()?;
        }
    }
    Ok(())
}

/// Batched samples as B single-instance draws, instance b from `stream_rng(seed, b)`, for
/// plans without messages; the others take the engine's batched pass (the same draws).
#[allow(clippy::too_many_arguments)]
fn sample_looped(
    plan: &RsPlan,
    ws: &mut Workspace,
    layout: &Layout,
    view: &View<'_>,
    batch: usize,
    beta: f64,
    seed: u64,
    out: &mut [i64],
) -> PyResult<()> {
    let n = layout.cards.len();
    for b in 0..batch {
        view.scatter(layout, b, ws.sorted_factor_tables_mut())?;
        let mut rng = stream_rng(seed, b as u64);
        let x = plan.sample(ws, beta, &mut rng).py()?;
        for (o, &xi) in out[b * n..(b + 1) * n].iter_mut().zip(x) {
            *o = xi as i64;
        }
    }
    Ok(())
}

#[pymethods]
impl EliminationPlan {
    /// Number of variables.
    #[getter]
    fn num_vars(slf: &Bound<'_, Self>) -> PyResult<usize> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.plan.num_vars())
    }

    /// Number of factors.
    #[getter]
    fn num_factors(slf: &Bound<'_, Self>) -> PyResult<usize> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.plan.num_factors())
    }

    /// Induced width of the elimination order.
    #[getter]
    fn induced_width(slf: &Bound<'_, Self>) -> PyResult<usize> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.plan.induced_width())
    }

    /// The elimination order (variable indices).
    #[getter]
    fn order(slf: &Bound<'_, Self>) -> PyResult<Vec<usize>> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.plan.order().vars().iter().map(|v| v.index()).collect())
    }

    /// Number of table entries of all factors together (the length of a packed table array).
    #[getter]
    fn total_entries(slf: &Bound<'_, Self>) -> PyResult<usize> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.layout.total)
    }

    /// Offset of every factor's table in the packed layout.
    #[getter]
    fn factor_offsets(slf: &Bound<'_, Self>) -> PyResult<Vec<usize>> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.layout.offsets.clone())
    }

    /// Every factor's scope, in declared order.
    #[getter]
    fn scopes(slf: &Bound<'_, Self>) -> PyResult<Vec<Vec<usize>>> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.layout.scopes.clone())
    }

    /// Cardinality of every variable.
    #[getter]
    fn cards(slf: &Bound<'_, Self>) -> PyResult<Vec<usize>> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(this.layout.cards.clone())
    }

    /// Refills the single-instance tables (declared scope order; a list of per-factor arrays
    /// or one packed array). On error the previous values are kept.
    fn set_tables(
        slf: &Bound<'_, Self>,
        py: Python<'_>,
        tables: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        this.refill_single(py, tables)
    }

    /// The current single-instance tables, packed (declared scope order, factor after factor).
    fn tables<'py>(slf: &Bound<'py, Self>, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let guard = shared(slf)?;
        let this = &*guard;
        let stored = this.ws.sorted_factor_tables();
        let packed: Vec<f64> = this.layout.perm.iter().map(|&j| stored[j]).collect();
        Ok(packed.into_pyarray(py))
    }

    /// max_x Σ_k f_k(x) and a maximising assignment (int64 array); refills first when
    /// `tables` is given.
    #[pyo3(signature = (tables=None))]
    fn max<'py>(
        slf: &Bound<'py, Self>,
        py: Python<'py>,
        tables: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<(f64, Bound<'py, PyArray1<i64>>)> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        if let Some(t) = tables {
            this.refill_single(py, t)?;
        }
        let (plan, ws) = (&this.plan, &mut this.ws);
        let (value, x) = py.detach(|| -> PyResult<(f64, Vec<i64>)> {
            let value = plan.max(ws).py()?;
            Ok((value, ws.assignment().iter().map(|&a| a as i64).collect()))
        })?;
        Ok((value, x.into_pyarray(py)))
    }

    /// ln Z = ln Σ_x exp(β Σ_k f_k(x)) (β = `beta` > 0); refills first when `tables` is given.
    #[pyo3(signature = (beta=1.0, tables=None))]
    fn ln_partition(
        slf: &Bound<'_, Self>,
        py: Python<'_>,
        beta: f64,
        tables: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<f64> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        if let Some(t) = tables {
            this.refill_single(py, t)?;
        }
        let (plan, ws) = (&this.plan, &mut this.ws);
        py.detach(|| plan.ln_partition(ws, beta)).py()
    }

    /// ln Z and the marginals of p(x) ∝ exp(β Σ_k f_k(x)): returns
    /// `(ln_z, var_marginals, factor_marginals)`, `var_marginals[v]` of shape `(cards[v],)` and
    /// `factor_marginals[k]` shaped like factor k's declared scope. `ValueError` when every
    /// assignment has −∞ log-potential (no distribution), as `sample` raises.
    #[pyo3(signature = (beta=1.0, tables=None))]
    fn marginals<'py>(
        slf: &Bound<'py, Self>,
        py: Python<'py>,
        beta: f64,
        tables: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<MarginalsOut<'py>> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        if let Some(t) = tables {
            this.refill_single(py, t)?;
        }
        let (plan, ws, layout) = (&this.plan, &mut this.ws, &this.layout);
        let (ln_z, vars, facs) = py.detach(|| -> PyResult<_> {
            let ln_z = plan.marginals(ws, beta).py()?;
            if ln_z == f64::NEG_INFINITY {
                // The engine's marginals are NaN there; `sample` raises the same error.
                return Err(coordinated_rl::Error::Infeasible).py();
            }
            let vars: Vec<Vec<f64>> = (0..layout.cards.len())
                .map(|v| ws.var_marginal(VarId::new(v)).to_vec())
                .collect();
            let mut facs = Vec::with_capacity(layout.sizes.len());
            for (k, &s) in layout.sizes.iter().enumerate() {
                let mut out = vec![0.0; s];
                ws.copy_factor_marginal(FactorId::new(k), &mut out).py()?;
                facs.push(out);
            }
            Ok((ln_z, vars, facs))
        })?;
        let vars = vars.into_iter().map(|v| v.into_pyarray(py)).collect();
        let facs = facs
            .into_iter()
            .enumerate()
            .map(|(k, f)| {
                f.into_pyarray(py)
                    .reshape(this.layout.fcards[k].clone())
                    .map(Bound::into_any)
            })
            .collect::<PyResult<Vec<_>>>()?;
        Ok((ln_z, vars, facs))
    }

    /// `num_samples` exact draws from p(x) ∝ exp(β Σ_k f_k(x)), shape `(num_samples, num_vars)`,
    /// reproducible from `seed` (one generator, `stream_rng(seed, 0)`, for all draws).
    #[pyo3(signature = (beta=1.0, seed=0, num_samples=1, tables=None))]
    fn sample<'py>(
        slf: &Bound<'py, Self>,
        py: Python<'py>,
        beta: f64,
        seed: u64,
        num_samples: usize,
        tables: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray2<i64>>> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        if let Some(t) = tables {
            this.refill_single(py, t)?;
        }
        let n = this.layout.cards.len();
        this.cap
            .check_elements::<i64>("samples", num_samples as u128 * n as u128)
            .py()?;
        let (plan, ws) = (&this.plan, &mut this.ws);
        let flat = py.detach(|| -> PyResult<Vec<i64>> {
            let mut rng = stream_rng(seed, 0);
            let mut out = Vec::with_capacity(num_samples * n);
            for _ in 0..num_samples {
                let x = plan.sample(ws, beta, &mut rng).py()?;
                out.extend(x.iter().map(|&a| a as i64));
            }
            Ok(out)
        })?;
        let arr = Array2::from_shape_vec((num_samples, n), flat)
            .map_err(|e| value_error(e.to_string()))?;
        Ok(arr.into_pyarray(py))
    }

    /// Batched max over a leading batch axis: `tables` is a list of per-factor arrays of shape
    /// `(B, *cards)` / `(B, entries)`, or one packed array `(B, total_entries)`. Returns
    /// `(values (B,), assignments (B, num_vars))`, identical to B single calls. Does not touch
    /// the single-instance tables.
    fn max_batch<'py>(
        slf: &Bound<'py, Self>,
        py: Python<'py>,
        tables: &Bound<'py, PyAny>,
    ) -> PyResult<MaxBatchOut<'py>> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        let parsed = Parsed::parse(py, tables, &this.layout, true)?;
        let b = parsed.batch_size()?;
        let view = parsed.view()?;
        let n = this.layout.cards.len();
        if this.without_messages() {
            // Nothing to eliminate jointly: single passes (the batch workspace needs messages).
            let Self {
                plan,
                loop_ws,
                layout,
                ..
            } = this;
            let ws = loop_ws.get_or_insert_with(|| plan.workspace());
            let (values, assign) = py.detach(|| -> PyResult<(Vec<f64>, Vec<i64>)> {
                let (mut values, mut assign) = (Vec::with_capacity(b), Vec::with_capacity(b * n));
                for i in 0..b {
                    view.scatter(layout, i, ws.sorted_factor_tables_mut())?;
                    values.push(plan.max(ws).py()?);
                    assign.extend(ws.assignment().iter().map(|&a| a as i64));
                }
                Ok((values, assign))
            })?;
            return Ok((
                values.into_pyarray(py),
                Self::assignments_array(py, b, n, assign)?,
            ));
        }
        let Self {
            plan,
            batch,
            layout,
            scratch,
            cap,
            ..
        } = this;
        let (values, assign) = py.detach(|| -> PyResult<(Vec<f64>, Vec<i64>)> {
            let bws = Self::filled_batch(plan, batch, b, *cap, &view, layout, scratch)?;
            let values = plan.max_batch(bws).py()?.to_vec();
            let mut assign = Vec::with_capacity(b * n);
            for i in 0..b {
                assign.extend(bws.assignment(i).iter().map(|&a| a as i64));
            }
            Ok((values, assign))
        })?;
        Ok((
            values.into_pyarray(py),
            Self::assignments_array(py, b, n, assign)?,
        ))
    }

    /// Batched ln Z (same `tables` as `max_batch`); returns an array of B values identical to
    /// B single calls.
    #[pyo3(signature = (tables, beta=1.0))]
    fn ln_partition_batch<'py>(
        slf: &Bound<'py, Self>,
        py: Python<'py>,
        tables: &Bound<'py, PyAny>,
        beta: f64,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        let parsed = Parsed::parse(py, tables, &this.layout, true)?;
        let b = parsed.batch_size()?;
        let view = parsed.view()?;
        if this.without_messages() {
            let Self {
                plan,
                loop_ws,
                layout,
                ..
            } = this;
            let ws = loop_ws.get_or_insert_with(|| plan.workspace());
            let values = py.detach(|| -> PyResult<Vec<f64>> {
                let mut values = Vec::with_capacity(b);
                for i in 0..b {
                    view.scatter(layout, i, ws.sorted_factor_tables_mut())?;
                    values.push(plan.ln_partition(ws, beta).py()?);
                }
                Ok(values)
            })?;
            return Ok(values.into_pyarray(py));
        }
        let Self {
            plan,
            batch,
            layout,
            scratch,
            cap,
            ..
        } = this;
        let values = py.detach(|| -> PyResult<Vec<f64>> {
            let bws = Self::filled_batch(plan, batch, b, *cap, &view, layout, scratch)?;
            Ok(plan.ln_partition_batch(bws, beta).py()?.to_vec())
        })?;
        Ok(values.into_pyarray(py))
    }

    /// Batched marginals: `(ln_z (B,), var_marginals, factor_marginals)`, `var_marginals[v]`
    /// of shape `(B, cards[v])` and `factor_marginals[k]` of shape `(B, *cards of factor k)`
    /// in its declared scope order; identical to B single calls (`ValueError` naming the first
    /// infeasible instance).
    #[pyo3(signature = (tables, beta=1.0))]
    fn marginals_batch<'py>(
        slf: &Bound<'py, Self>,
        py: Python<'py>,
        tables: &Bound<'py, PyAny>,
        beta: f64,
    ) -> PyResult<MarginalsBatchOut<'py>> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        let parsed = Parsed::parse(py, tables, &this.layout, true)?;
        let b = parsed.batch_size()?;
        let view = parsed.view()?;
        let per_instance: u128 = this.layout.cards.iter().map(|&c| c as u128).sum::<u128>() + 1;
        this.cap
            .check_elements::<f64>("batched marginals", per_instance * b as u128)
            .py()?;
        let single = this.without_messages();
        let Self {
            plan,
            loop_ws,
            batch,
            layout,
            scratch,
            cap,
            ..
        } = this;
        let (ln_z, vars, facs) = py.detach(|| -> PyResult<_> {
            let mut ln_z = vec![0.0; b];
            let mut vars: Vec<Vec<f64>> = layout.cards.iter().map(|&c| vec![0.0; b * c]).collect();
            let mut facs: Vec<Vec<f64>> = layout.sizes.iter().map(|&s| vec![0.0; b * s]).collect();
            if single {
                let ws = loop_ws.get_or_insert_with(|| plan.workspace());
                let (z, vm, fm) = (&mut ln_z, &mut vars, &mut facs);
                marginals_looped(plan, ws, layout, &view, b, beta, z, vm, fm)?;
                return Ok((ln_z, vars, facs));
            }
            // The engine's batched pass (bit-identical to single passes).
            let bws = Self::filled_batch(plan, batch, b, *cap, &view, layout, scratch)?;
            ln_z.copy_from_slice(plan.marginals_batch(bws, beta).py()?);
            for (v, out) in vars.iter_mut().enumerate() {
                let c = layout.cards[v];
                for i in 0..b {
                    out[i * c..(i + 1) * c].copy_from_slice(bws.var_marginal(i, VarId::new(v)));
                }
            }
            for (k, out) in facs.iter_mut().enumerate() {
                let s = layout.sizes[k];
                for i in 0..b {
                    bws.copy_factor_marginal(i, FactorId::new(k), &mut out[i * s..(i + 1) * s])
                        .py()?;
                }
            }
            Ok((ln_z, vars, facs))
        })?;
        if let Some(i) = ln_z.iter().position(|&z| z == f64::NEG_INFINITY) {
            return Err(value_error(format!(
                "instance {i}: {} (its marginals are undefined)",
                coordinated_rl::Error::Infeasible
            )));
        }
        let vars = vars
            .into_iter()
            .enumerate()
            .map(|(v, m)| {
                Array2::from_shape_vec((b, this.layout.cards[v]), m)
                    .map(|a| a.into_pyarray(py))
                    .map_err(|e| value_error(e.to_string()))
            })
            .collect::<PyResult<Vec<_>>>()?;
        let facs = facs
            .into_iter()
            .enumerate()
            .map(|(k, f)| {
                let mut shape = vec![b];
                shape.extend(this.layout.fcards[k].iter().copied());
                f.into_pyarray(py).reshape(shape).map(Bound::into_any)
            })
            .collect::<PyResult<Vec<_>>>()?;
        Ok((ln_z.into_pyarray(py), vars, facs))
    }

    /// Batched samples: one exact draw per instance, shape `(B, num_vars)`; instance b draws
    /// from `stream_rng(seed, b)`, so instance 0 equals `sample(beta, seed)` on its tables.
    #[pyo3(signature = (tables, beta=1.0, seed=0))]
    fn sample_batch<'py>(
        slf: &Bound<'py, Self>,
        py: Python<'py>,
        tables: &Bound<'py, PyAny>,
        beta: f64,
        seed: u64,
    ) -> PyResult<Bound<'py, PyArray2<i64>>> {
        let mut guard = exclusive(slf)?;
        let this = &mut *guard;
        let parsed = Parsed::parse(py, tables, &this.layout, true)?;
        let b = parsed.batch_size()?;
        let view = parsed.view()?;
        let n = this.layout.cards.len();
        this.cap
            .check_elements::<i64>("batched samples", n as u128 * b as u128)
            .py()?;
        let single = this.without_messages();
        let Self {
            plan,
            loop_ws,
            batch,
            layout,
            scratch,
            cap,
            ..
        } = this;
        let flat = py.detach(|| -> PyResult<Vec<i64>> {
            let mut out = vec![0i64; b * n];
            if single {
                let ws = loop_ws.get_or_insert_with(|| plan.workspace());
                sample_looped(plan, ws, layout, &view, b, beta, seed, &mut out)?;
                return Ok(out);
            }
            // The engine's batched pass: instance b draws from instance_rng(seed, b), which is
            // stream_rng(seed, b), bit for bit the single-instance draws.
            let bws = Self::filled_batch(plan, batch, b, *cap, &view, layout, scratch)?;
            let x = plan.sample_batch(bws, beta, seed).py()?;
            for (o, &xi) in out.iter_mut().zip(x) {
                *o = xi as i64;
            }
            Ok(out)
        })?;
        Self::assignments_array(py, b, n, flat)
    }

    /// Pickling (and `copy.deepcopy`): the graph's structure, the current single-instance
    /// tables, the elimination order, the entry cap and the memory cap; unpickling recompiles
    /// with that order (the same plan) through the checked constructors. Batch workspaces are
    /// not carried (the next batched call builds them).
    #[allow(clippy::type_complexity)]
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
        py: Python<'py>,
    ) -> PyResult<(
        Bound<'py, PyAny>,
        (
            Vec<usize>,
            Vec<Vec<usize>>,
            Bound<'py, PyArray1<f64>>,
            Vec<usize>,
            u64,
            u64,
        ),
    )> {
        let guard = shared(slf)?;
        let this = &*guard;
        let stored = this.ws.sorted_factor_tables();
        let packed: Vec<f64> = this.layout.perm.iter().map(|&j| stored[j]).collect();
        let order = this.plan.order().vars().iter().map(|v| v.index()).collect();
        let restore = py
            .import("coordinated_rl._core")?
            .getattr("_restore_plan")?;
        Ok((
            restore,
            (
                this.layout.cards.clone(),
                this.layout.scopes.clone(),
                packed.into_pyarray(py),
                order,
                this.max_entries,
                this.cap.bytes(),
            ),
        ))
    }

    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        let guard = shared(slf)?;
        let this = &*guard;
        Ok(format!(
            "EliminationPlan(num_vars={}, num_factors={}, induced_width={})",
            this.plan.num_vars(),
            this.plan.num_factors(),
            this.plan.induced_width()
        ))
    }
}

/// Rebuilds a pickled [`EliminationPlan`] (the inverse of its `__reduce__`) through the checked
/// graph constructor and `compile` with the saved order and caps.
#[pyfunction]
pub fn _restore_plan(
    py: Python<'_>,
    cards: Vec<usize>,
    scopes: Vec<Vec<usize>>,
    tables: &Bound<'_, PyAny>,
    order: Vec<usize>,
    max_entries: u64,
    memory_cap_bytes: u64,
) -> PyResult<EliminationPlan> {
    let graph = CoordinationGraph::new(py, cards, scopes, Some(tables), Some(memory_cap_bytes))?;
    graph.compile(
        py,
        "min-fill",
        Some(order),
        Some(max_entries),
        Some(memory_cap_bytes),
    )
}
