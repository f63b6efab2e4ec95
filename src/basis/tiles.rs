//! Tile coding: continuous local observations as discrete state variables, so that every
//! learner of the crate runs on a simulator whose states are not discrete.
//!
//! A [`TileGroup`] covers a few dimensions of an observation (for example one agent's
//! position and speed, or the queue lengths of the approach two signals share) with
//! `tilings` offset grids of `tiles` tiles per dimension (Sutton & Barto, *Reinforcement
//! Learning*, 2nd ed., §9.5.4: tiling k is displaced by k/tilings of a tile times the first odd
//! integers 1, 3, 5, … per dimension, which Miller & Glanz recommend over uniform
//! displacements). Each tiling of each group is one discrete state variable whose value is
//! the index of the tile the observation falls in; a value outside `[low, high]` counts as the
//! nearest edge. An indicator block over such a variable and a few agents' actions
//! ([`TileCoding::add_blocks`]) is a linear function of the tile features over that scope: the
//! Q-function stays a sum of local terms, conditioned and eliminated exactly as for a factored
//! model.
//!
//! [`Tiled`] wraps any simulator with an observation function and carries, next to each
//! simulator state, its tile indices and its observation ([`TiledState`], whose
//! [`QState::discrete`] tile blocks read and whose [`QState::real`] real blocks may read). The learners need nothing else: coordinated Q-learning, policy gradient,
//! [`lspi_collected`](crate::learn::lspi::lspi_collected) and the greedy policy accept any
//! simulator whose state implements [`QState`].
//!
//! Real-valued feature families (radial basis functions, polynomials) read the observation
//! itself instead: [`super::real`].

use rand::Rng;

use super::{Basis, QState};
use crate::error::{Error, Result};
use crate::mdp::{AgentId, Simulator, StateVar, StepStatus};

/// One group of observation dimensions tiled together.
#[derive(Clone, Debug, PartialEq)]
pub struct TileGroup {
    /// The observation dimensions it covers (indices into the observation).
    pub dims: Vec<usize>,
    /// Per dimension, the low end of its range.
    pub low: Vec<f64>,
    /// Per dimension, the high end of its range.
    pub high: Vec<f64>,
    /// Tiles per dimension across the range (each tiling has one more, to cover its offset).
    pub tiles: usize,
    /// Offset tilings (at least 1).
    pub tilings: usize,
}

/// Most dimensions in one group.
pub const MAX_TILE_DIMS: usize = 8;
/// Most tiles per dimension of a group.
pub const MAX_TILES: usize = 1 << 12;
/// Most tilings of one group.
pub const MAX_TILINGS: usize = 1 << 10;
/// Most variables (groups × tilings) of one coding.
pub const MAX_TILE_VARS: usize = 1 << 20;
/// Most values of one tiling's variable (tiles per dimension plus one, to the power of the
/// group's dimensions).
pub const MAX_TILING_VALUES: usize = 1 << 20;

/// Most dimensions of a tiled observation (each tiled state stores its observation).
pub const MAX_OBSERVATION_LEN: usize = 1 << 20;

/// The tilings of an observation: one discrete state variable per (group, tiling), in group
/// order, each group's tilings consecutive.
#[derive(Clone, Debug, PartialEq)]
pub struct TileCoding {
    observation_len: usize,
    groups: Vec<TileGroup>,
    /// First variable of each group, and the total at the end.
    starts: Vec<usize>,
    cards: Vec<usize>,
}

impl TileCoding {
    /// The tilings of `groups` over observations of `observation_len` values.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the group and field for a group without dimensions, a
    /// dimension outside the observation or repeated, a range that is not finite or empty
    /// (`high ≤ low`, or a tile width that is not a normal float), `low`/`high` not one per
    /// dimension, `tiles` or `tilings` of 0, more than [`MAX_TILE_DIMS`] dimensions,
    /// [`MAX_TILES`] tiles or [`MAX_TILINGS`] tilings, a tiling of more than
    /// [`MAX_TILING_VALUES`] values, more than [`MAX_TILE_VARS`] variables in all, or an
    /// observation of more than [`MAX_OBSERVATION_LEN`] dimensions.
    pub fn new(observation_len: usize, groups: Vec<TileGroup>) -> Result<Self> {
        if observation_len > MAX_OBSERVATION_LEN {
            return Err(Error::InvalidConfig {
                field: "TileCoding observation_len".into(),
                value: observation_len.to_string(),
                reason: format!("must be at most {MAX_OBSERVATION_LEN}"),
            });
        }
        let mut starts = vec![0];
        let mut cards = Vec::new();
        for (g, group) in groups.iter().enumerate() {
            let bad = |field: &str, value: String, reason: &str| Error::InvalidConfig {
                field: format!("TileGroup[{g}].{field}"),
                value,
                reason: reason.into(),
            };
            let d = group.dims.len();
            if d == 0 || d > MAX_TILE_DIMS {
                return Err(bad(
                    "dims",
                    format!("{:?}", group.dims),
                    "must name 1 to 8 observation dimensions",
                ));
            }
            let mut sorted = group.dims.clone();
            sorted.sort_unstable();
            if sorted.windows(2).any(|w| w[0] == w[1]) || sorted[d - 1] >= observation_len {
                return Err(bad(
                    "dims",
                    format!("{:?}", group.dims),
                    &format!("must be distinct dimensions below {observation_len}"),
                ));
            }
            if group.low.len() != d || group.high.len() != d {
                return Err(bad(
                    "low/high",
                    format!("{} and {}", group.low.len(), group.high.len()),
                    "must hold one value per dimension",
                ));
            }
            if let Some(k) = (0..d).find(|&k| {
                let width = (group.high[k] - group.low[k]) / group.tiles.max(1) as f64;
                let finite = group.low[k].is_finite() && group.high[k].is_finite();
                !(finite && width.is_normal() && width > 0.0)
            }) {
                return Err(bad(
                    "low/high",
                    format!("[{}, {}]", group.low[k], group.high[k]),
                    "must be finite with high > low and a tile width that is a normal float",
                ));
            }
            if group.tiles == 0 || group.tiles > MAX_TILES {
                return Err(bad(
                    "tiles",
                    group.tiles.to_string(),
                    "must lie in 1..=4096",
                ));
            }
            if group.tilings == 0 || group.tilings > MAX_TILINGS {
                return Err(bad(
                    "tilings",
                    group.tilings.to_string(),
                    "must lie in 1..=1024",
                ));
            }
            if cards.len() + group.tilings > MAX_TILE_VARS {
                return Err(bad(
                    "tilings",
                    group.tilings.to_string(),
                    "the coding would have more than 2^20 variables",
                ));
            }
            let values = (0..d).try_fold(1usize, |acc, _| {
                acc.checked_mul(group.tiles + 1)
                    .filter(|&v| v <= MAX_TILING_VALUES)
            });
            let Some(values) = values else {
                return Err(bad(
                    "tiles",
                    group.tiles.to_string(),
                    "(tiles + 1)^dims must be at most 2^20 values per tiling",
                ));
            };
            cards.extend(std::iter::repeat_n(values, group.tilings));
            starts.push(cards.len());
        }
        Ok(TileCoding {
            observation_len,
            groups,
            starts,
            cards,
        })
    }

    /// The values of the observation it reads.
    pub fn observation_len(&self) -> usize {
        self.observation_len
    }

    /// The groups.
    pub fn groups(&self) -> &[TileGroup] {
        &self.groups
    }

    /// The cardinality of every variable (one per group and tiling).
    pub fn cards(&self) -> &[usize] {
        &self.cards
    }

    /// The variables of group `group`, one per tiling.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for a group that does not exist.
    pub fn vars(&self, group: usize) -> Result<Vec<StateVar>> {
        if group >= self.groups.len() {
            return Err(Error::InvalidConfig {
                field: "group".into(),
                value: group.to_string(),
                reason: format!("the coding has {} groups", self.groups.len()),
            });
        }
        Ok((self.starts[group]..self.starts[group + 1])
            .map(StateVar::new)
            .collect())
    }

    /// The tile indices of the observation whose dimension `d` is `observe(d)`, into `out`
    /// (one per variable).
    ///
    /// Tiling t of a group with D dimensions shifts dimension k's grid by
    /// ((2k + 1) · t / tilings mod 1) of a tile; the tile of dimension k is
    /// ⌊(x_k − low_k) / width_k + shift⌋ clamped to 0..=tiles, and the variable's value is the
    /// row-major index of the D tiles. A non-finite observation counts as `low` (NaN) or the
    /// nearer edge (±∞).
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] when `out` does not have one slot per variable.
    pub fn encode(&self, observe: impl Fn(usize) -> f64, out: &mut [usize]) -> Result<()> {
        if out.len() != self.cards.len() {
            return Err(Error::ShapeMismatch {
                what: "tile indices (one per group and tiling)".into(),
                expected: self.cards.len().to_string(),
                got: out.len().to_string(),
            });
        }
        let mut v = 0;
        // Each dimension of a group read once, in tile widths from `low` (NaN: none).
        let mut scaled = [0.0f64; MAX_TILE_DIMS];
        for group in &self.groups {
            let tiles = group.tiles;
            for (k, &d) in group.dims.iter().enumerate() {
                let width = (group.high[k] - group.low[k]) / tiles as f64;
                scaled[k] = (observe(d) - group.low[k]) / width;
            }
            for t in 0..group.tilings {
                let mut index = 0;
                for (k, &x) in scaled[..group.dims.len()].iter().enumerate() {
                    let shift = (((2 * k + 1) * t) % group.tilings) as f64 / group.tilings as f64;
                    let pos = if x.is_nan() { 0.0 } else { x + shift };
                    // Clamped (as f64, so that ±∞ and huge values land on an edge).
                    let tile = pos.floor().clamp(0.0, tiles as f64) as usize;
                    index = index * (tiles + 1) + tile;
                }
                out[v] = index;
                v += 1;
            }
        }
        Ok(())
    }

    /// Adds to `basis` one indicator block per tiling of `group` over the actions of
    /// `agents`, owned by `owner`: the tile features of that group for those agents' joint
    /// actions. `basis` must have been made with [`TileCoding::cards`] as its state variables
    /// (or with them first).
    ///
    /// # Errors
    /// As [`TileCoding::vars`] and [`Basis::add_indicator`]; [`Error::ShapeMismatch`] when a
    /// variable of the group has another cardinality in `basis` (or is missing).
    pub fn add_blocks(
        &self,
        basis: &mut Basis,
        group: usize,
        owner: AgentId,
        agents: &[AgentId],
    ) -> Result<()> {
        let vars = self.vars(group)?;
        for &var in &vars {
            let (i, want) = (var.index(), self.cards[var.index()]);
            match basis.state_cards().get(i) {
                Some(&c) if c == want => {}
                got => {
                    return Err(Error::ShapeMismatch {
                        what: format!(
                            "cardinality of state variable {i} of the basis (tiles of group {group})"
                        ),
                        expected: want.to_string(),
                        got: got.map_or("no such variable".into(), |c| c.to_string()),
                    });
                }
            }
        }
        for (t, var) in vars.into_iter().enumerate() {
            basis.add_indicator(
                format!("tiles[{group}.{t}]"),
                owner,
                vec![var],
                agents.to_vec(),
            )?;
        }
        Ok(())
    }
}

/// A simulator state with its tile indices: what [`Tiled`] steps. The learners read its
/// [`QState::discrete`] (also [`AsRef<[usize]>`]), the tile indices, and its
/// [`QState::real`], the observation the tiles were computed from (so that a basis can mix
/// tile blocks with real blocks of the same observation: [`super::real`]); `inner` is the
/// wrapped simulator's own state.
#[derive(Clone, Debug, PartialEq)]
pub struct TiledState<S> {
    /// The wrapped simulator's state.
    pub inner: S,
    /// Its tile indices ([`TileCoding::encode`] of its observation).
    pub tiles: Vec<usize>,
    /// Its observation: dimension d for every d below [`TileCoding::observation_len`].
    pub observation: Vec<f64>,
}

impl<S> AsRef<[usize]> for TiledState<S> {
    fn as_ref(&self) -> &[usize] {
        &self.tiles
    }
}

impl<S> QState for TiledState<S> {
    /// The tile indices.
    fn discrete(&self) -> &[usize] {
        &self.tiles
    }

    /// The observation.
    fn real(&self) -> &[f64] {
        &self.observation
    }
}

/// A simulator seen through a tile coding of its observations: the same transitions and
/// rewards, states carried with their observation and tile indices ([`TiledState`]).
///
/// `observe(state, d)` is dimension d of the state's observation; it is called for every d
/// below [`TileCoding::observation_len`] at each reset and step (the observation is stored
/// whole, whether or not a group tiles that dimension).
#[derive(Clone, Debug)]
pub struct Tiled<E, F> {
    env: E,
    coding: TileCoding,
    observe: F,
}

impl<E, F> Tiled<E, F>
where
    E: Simulator,
    F: Fn(&E::State, usize) -> f64,
{
    /// `env` through `coding`, with the observation function `observe`.
    pub fn new(env: E, coding: TileCoding, observe: F) -> Self {
        Tiled {
            env,
            coding,
            observe,
        }
    }

    /// The tile coding.
    pub fn coding(&self) -> &TileCoding {
        &self.coding
    }

    /// The wrapped simulator.
    pub fn inner(&self) -> &E {
        &self.env
    }

    /// The tiled state of one of the wrapped simulator's states.
    pub fn tiled(&self, inner: E::State) -> TiledState<E::State> {
        let mut state = TiledState {
            inner,
            tiles: Vec::new(),
            observation: Vec::new(),
        };
        self.encode(&mut state);
        state
    }

    /// Writes the observation and the tiles of `state.inner` (no allocation once the
    /// buffers have grown).
    fn encode(&self, state: &mut TiledState<E::State>) {
        let TiledState {
            inner,
            tiles,
            observation,
        } = state;
        observation.clear();
        observation.extend((0..self.coding.observation_len()).map(|d| (self.observe)(inner, d)));
        tiles.resize(self.coding.cards.len(), 0);
        // `tiles` has one slot per variable and `observation` every dimension the groups read
        // (checked by `TileCoding::new`).
        let _ = self.coding.encode(|d| observation[d], tiles);
    }
}

impl<E, F> Simulator for Tiled<E, F>
where
    E: Simulator,
    F: Fn(&E::State, usize) -> f64,
{
    type State = TiledState<E::State>;

    fn num_agents(&self) -> usize {
        self.env.num_agents()
    }

    fn action_counts(&self) -> &[usize] {
        self.env.action_counts()
    }

    fn discount(&self) -> f64 {
        self.env.discount()
    }

    fn state_heap_bytes(&self) -> usize {
        self.env
            .state_heap_bytes()
            .saturating_add(
                self.coding
                    .cards
                    .len()
                    .saturating_mul(std::mem::size_of::<usize>()),
            )
            .saturating_add(
                self.coding
                    .observation_len()
                    .saturating_mul(std::mem::size_of::<f64>()),
            )
    }

    fn reset(&self, rng: &mut dyn Rng) -> Self::State {
        self.tiled(self.env.reset(rng))
    }

    fn step_into(
        &self,
        state: &Self::State,
        joint_action: &[usize],
        next_state: &mut Self::State,
        rewards: &mut [f64],
        rng: &mut dyn Rng,
    ) -> Result<StepStatus> {
        let status = self.env.step_into(
            &state.inner,
            joint_action,
            &mut next_state.inner,
            rewards,
            rng,
        )?;
        self.encode(next_state);
        Ok(status)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn group(tiles: usize, tilings: usize) -> TileGroup {
        TileGroup {
            dims: vec![0, 2],
            low: vec![0.0, -1.0],
            high: vec![1.0, 1.0],
            tiles,
            tilings,
        }
    }

    /// The tile of every tiling against a direct computation of the offset grids.
    #[test]
    fn encode_matches_the_offset_grids() {
        let c = TileCoding::new(3, vec![group(4, 5)]).unwrap();
        assert_eq!(c.cards(), &[25; 5]);
        let mut out = vec![0; 5];
        for &(x, y) in &[
            (0.0, -1.0),
            (0.3, 0.2),
            (0.99, 0.99),
            (0.5, -0.5),
            (0.61, -0.13),
        ] {
            c.encode(|d| [x, 7.0, y][d], &mut out).unwrap();
            for (t, &o) in out.iter().enumerate() {
                // Tiling t shifts dimension 0 by (t mod 5)/5 of a tile, dimension 1 by
                // (3t mod 5)/5.
                let tx = (x / 0.25 + (t % 5) as f64 / 5.0).floor() as usize;
                let ty = ((y + 1.0) / 0.5 + ((3 * t) % 5) as f64 / 5.0).floor() as usize;
                assert_eq!(o, tx.min(4) * 5 + ty.min(4), "({x}, {y}) tiling {t}");
            }
        }
        // The tilings differ: some observation falls in different tiles of two tilings.
        c.encode(|d| [0.61, 7.0, -0.13][d], &mut out).unwrap();
        assert!(out.windows(2).any(|w| w[0] != w[1]));
        // Outside the range and non-finite: the edges.
        c.encode(|d| [-5.0, 0.0, f64::INFINITY][d], &mut out)
            .unwrap();
        assert!(out.iter().all(|&o| o == 4));
        c.encode(|d| [f64::NAN, 0.0, f64::NEG_INFINITY][d], &mut out)
            .unwrap();
        assert!(out.iter().all(|&o| o == 0));
        assert!(matches!(
            c.encode(|_| 0.0, &mut [0; 2]),
            Err(Error::ShapeMismatch { .. })
        ));
    }

    #[test]
    fn bad_groups_are_named() {
        let cases = [
            (
                TileGroup {
                    dims: vec![],
                    ..group(4, 1)
                },
                "TileGroup[0].dims",
            ),
            (
                TileGroup {
                    dims: vec![0, 0],
                    ..group(4, 1)
                },
                "TileGroup[0].dims",
            ),
            (
                TileGroup {
                    dims: vec![0, 3],
                    ..group(4, 1)
                },
                "TileGroup[0].dims",
            ),
            (
                TileGroup {
                    low: vec![0.0],
                    ..group(4, 1)
                },
                "TileGroup[0].low/high",
            ),
            (
                TileGroup {
                    high: vec![0.0, 1.0],
                    ..group(4, 1)
                },
                "TileGroup[0].low/high",
            ),
            (
                TileGroup {
                    low: vec![f64::NAN, 0.0],
                    ..group(4, 1)
                },
                "TileGroup[0].low/high",
            ),
            (group(0, 1), "TileGroup[0].tiles"),
            (group(4, 0), "TileGroup[0].tilings"),
            (
                TileGroup {
                    dims: vec![0, 1, 2],
                    low: vec![0.0; 3],
                    high: vec![1.0; 3],
                    ..group(4000, 1)
                },
                "TileGroup[0].tiles",
            ),
        ];
        for (g, field) in cases {
            match TileCoding::new(3, vec![group(2, 1), g]) {
                Err(Error::InvalidConfig { field: f, .. }) => {
                    assert_eq!(f, field.replace("[0]", "[1]"))
                }
                other => panic!("{field}: {other:?}"),
            }
        }
        let c = TileCoding::new(3, vec![group(2, 2), group(3, 1)]).unwrap();
        assert_eq!(c.vars(1).unwrap(), vec![StateVar::new(2)]);
        assert!(c.vars(2).is_err());
        assert!(c.vars(usize::MAX).is_err());
        // Huge tilings and degenerate ranges are refused, not allocated or divided by.
        for g in [
            group(4, usize::MAX),
            group(4, 1 << 40),
            TileGroup {
                low: vec![-1e308, -1.0],
                high: vec![1e308, 1.0],
                ..group(4, 1)
            },
            TileGroup {
                low: vec![0.0, 1.0],
                high: vec![1e-320, 2.0],
                ..group(4, 1)
            },
        ] {
            assert!(matches!(
                TileCoding::new(3, vec![g]),
                Err(Error::InvalidConfig { .. })
            ));
        }
        // A basis whose variables do not match the coding's is refused by add_blocks.
        let mut wrong = Basis::new(vec![3, 3, 3], vec![2]).unwrap();
        assert!(matches!(
            c.add_blocks(&mut wrong, 0, AgentId::new(0), &[AgentId::new(0)]),
            Err(Error::ShapeMismatch { .. })
        ));
        let mut right = Basis::new(c.cards().to_vec(), vec![2]).unwrap();
        c.add_blocks(&mut right, 0, AgentId::new(0), &[AgentId::new(0)])
            .unwrap();
        assert_eq!(right.blocks().len(), 2);
    }
}
