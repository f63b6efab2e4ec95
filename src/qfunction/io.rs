//! JSON files of linear Q-functions: structure, weights and a format version.

use serde::{Deserialize, Serialize};

use super::{LinearQFunction, QFUNCTION_FORMAT_VERSION};
use crate::basis::{Basis, BlockKind, FeatureBlock, RealFeatures, RealSpec};
use crate::elimination::PlanOptions;
use crate::error::{Error, Result};
use crate::mdp::AgentId;

/// The serialised form of a Q-function.
#[derive(Serialize, Deserialize)]
struct QFile {
    format_version: u32,
    state_cards: Vec<usize>,
    action_counts: Vec<usize>,
    /// Length of the real observation (absent, 0, in files without real blocks).
    #[serde(default, skip_serializing_if = "is_zero")]
    real_inputs: usize,
    blocks: Vec<BlockSpec>,
    weights: Vec<f64>,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

#[derive(Clone, Serialize, Deserialize, PartialEq, Debug)]
struct BlockSpec {
    name: String,
    owner: AgentId,
    state_scope: Vec<crate::mdp::StateVar>,
    agent_scope: Vec<AgentId>,
    kind: String,
    num_features: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    values: Option<Vec<f64>>,
    /// A real block's observation entries.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    inputs: Option<Vec<usize>>,
    /// A real block's family ([`crate::basis::RealFeatures::describe`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    family: Option<String>,
    /// A real block's family parameters ([`RealSpec`]; absent for a custom family): what
    /// [`LinearQFunction::from_json`] rebuilds it from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    spec: Option<RealSpec>,
}

impl BlockSpec {
    fn of(b: &FeatureBlock) -> Self {
        let (kind, values) = match b.kind() {
            BlockKind::Indicator => ("indicator", None),
            BlockKind::Tables { values, .. } => ("tables", Some(values.clone())),
            BlockKind::Custom { .. } => ("custom", None),
            BlockKind::Real { .. } => ("real", None),
        };
        let (inputs, family, spec) = match b.kind() {
            BlockKind::Real { inputs, features } => (
                Some(inputs.clone()),
                Some(features.describe().to_string()),
                features.spec().cloned(),
            ),
            _ => (None, None, None),
        };
        BlockSpec {
            name: b.name().to_string(),
            owner: b.owner(),
            state_scope: b.state_scope().to_vec(),
            agent_scope: b.agent_scope().to_vec(),
            kind: kind.into(),
            num_features: b.num_features(),
            values,
            inputs,
            family,
            spec,
        }
    }
}

impl BlockSpec {
    /// Whether the file's block `self` describes this Q-function's block `mine`: every field
    /// equal, except that a file written before real blocks recorded their parameters (no
    /// `spec`) matches whatever `mine` records.
    fn matches(&self, mine: &BlockSpec) -> bool {
        let spec = self.spec.is_none() || self.spec == mine.spec;
        spec && BlockSpec {
            spec: None,
            ..self.clone()
        } == BlockSpec {
            spec: None,
            ..mine.clone()
        }
    }
}

fn format_error(reason: impl Into<String>) -> Error {
    Error::Format {
        what: "Q-function file",
        reason: reason.into(),
    }
}

impl LinearQFunction {
    /// Serialises structure (scopes, kinds, tables), weights and a format version as JSON.
    /// Custom blocks are recorded by name and size, real blocks also by their observation
    /// entries and family ([`crate::basis::RealFeatures::describe`], part of the format) and,
    /// for the crate's families, their parameters ([`crate::basis::RealSpec`]), from which
    /// [`LinearQFunction::from_json`] rebuilds them; see
    /// [`LinearQFunction::load_weights_json`] for the others.
    ///
    /// # Errors
    /// Never for a valid Q-function (serde_json cannot fail on these types).
    pub fn to_json(&self) -> Result<String> {
        let file = QFile {
            format_version: QFUNCTION_FORMAT_VERSION,
            state_cards: self.basis.state_cards().to_vec(),
            action_counts: self.basis.action_counts().to_vec(),
            real_inputs: self.basis.real_inputs(),
            blocks: self.basis.blocks().iter().map(BlockSpec::of).collect(),
            weights: self.weights.clone(),
        };
        serde_json::to_string(&file).map_err(|e| format_error(e.to_string()))
    }

    fn parse_file(json: &str) -> Result<QFile> {
        let file: QFile = serde_json::from_str(json).map_err(|e| format_error(e.to_string()))?;
        if file.format_version != QFUNCTION_FORMAT_VERSION {
            return Err(format_error(format!(
                "format version {} (this build reads version {QFUNCTION_FORMAT_VERSION})",
                file.format_version
            )));
        }
        Ok(file)
    }

    /// Rebuilds a Q-function from [`to_json`](LinearQFunction::to_json) output.
    ///
    /// # Errors
    /// [`Error::Format`] for malformed JSON, another format version, a real block whose
    /// recorded family gives another number of features, or custom blocks and real blocks of
    /// a custom family (closures cannot be saved: rebuild the basis and use
    /// [`load_weights_json`](LinearQFunction::load_weights_json)); the basis errors otherwise.
    /// Real blocks of [`RealFeatures::rbf`] and [`RealFeatures::polynomial`] are rebuilt from
    /// their recorded parameters.
    pub fn from_json(json: &str, options: &PlanOptions) -> Result<Self> {
        let file = Self::parse_file(json)?;
        // The recorded sizes must add up to the weights before any block is built (a small
        // file could otherwise name large families).
        let recorded = file
            .blocks
            .iter()
            .try_fold(0usize, |acc, b| acc.checked_add(b.num_features));
        if recorded != Some(file.weights.len()) {
            return Err(format_error(format!(
                "the blocks record {} features, the file has {} weights",
                recorded.map_or_else(|| "more than usize::MAX".to_string(), |r| r.to_string()),
                file.weights.len()
            )));
        }
        let mut basis =
            Basis::with_real_inputs(file.state_cards, file.real_inputs, file.action_counts)?;
        for b in file.blocks {
            match (b.kind.as_str(), b.values) {
                ("indicator", None) => {
                    basis.add_indicator(b.name, b.owner, b.state_scope, b.agent_scope)?;
                }
                ("tables", Some(values)) => {
                    basis.add_tables(
                        b.name,
                        b.owner,
                        b.state_scope,
                        b.agent_scope,
                        b.num_features,
                        values,
                    )?;
                }
                ("real", values) if b.spec.is_some() => {
                    let (Some(spec), Some(inputs)) = (&b.spec, b.inputs) else {
                        return Err(format_error(format!(
                            "real block {:?} records no observation entries",
                            b.name
                        )));
                    };
                    if values.is_some() || !b.state_scope.is_empty() {
                        return Err(format_error(format!(
                            "real block {:?} records tables or state variables",
                            b.name
                        )));
                    }
                    let features = RealFeatures::from_spec(spec)?;
                    if let Some(family) = &b.family
                        && family != features.describe()
                    {
                        return Err(format_error(format!(
                            "real block {:?}: its parameters give the family {:?}, the file \
                             names {family:?}",
                            b.name,
                            features.describe()
                        )));
                    }
                    let name = b.name.clone();
                    basis.add_real(b.name, b.owner, inputs, b.agent_scope, features)?;
                    let built = basis.blocks().last().map_or(0, |blk| blk.num_features());
                    if built != b.num_features {
                        return Err(format_error(format!(
                            "real block {name:?}: its family gives {built} features, the file \
                             records {}",
                            b.num_features
                        )));
                    }
                }
                ("custom", _) | ("real", _) => {
                    return Err(format_error(format!(
                        "block {:?} is a {} block (a closure): rebuild the basis and call \
                         load_weights_json",
                        b.name, b.kind
                    )));
                }
                (kind, _) => return Err(format_error(format!("unknown block kind {kind:?}"))),
            }
        }
        let mut q = LinearQFunction::new(basis, options)?;
        q.set_weights(&file.weights)?;
        Ok(q)
    }

    /// Loads the weights of a file written for this very structure.
    ///
    /// # Errors
    /// [`Error::Format`] when the file's version, variables (state cardinalities, actions,
    /// length of the real observation) or blocks (names, owners, scopes, kinds, sizes,
    /// tables, a real block's inputs and family) differ from this Q-function's.
    pub fn load_weights_json(&mut self, json: &str) -> Result<()> {
        let file = Self::parse_file(json)?;
        if file.state_cards != self.basis.state_cards()
            || file.action_counts != self.basis.action_counts()
            || file.real_inputs != self.basis.real_inputs()
        {
            return Err(format_error("the file is for other state or action spaces"));
        }
        let mine: Vec<BlockSpec> = self.basis.blocks().iter().map(BlockSpec::of).collect();
        if file.blocks.len() != mine.len() {
            return Err(format_error(format!(
                "the file has {} blocks, this Q-function {}",
                file.blocks.len(),
                mine.len()
            )));
        }
        if let Some((k, (a, _))) = file
            .blocks
            .iter()
            .zip(&mine)
            .enumerate()
            .find(|(_, (a, b))| !a.matches(b))
        {
            return Err(format_error(format!(
                "block {k} ({:?}) differs from this Q-function's",
                a.name
            )));
        }
        self.set_weights(&file.weights)
    }
}
