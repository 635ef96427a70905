//! The possible links of the team and their prediction under a joint action.
//!
//! Nodes are robots `0..n` in request order, then anchors `n..n+o`. The possible links are
//! every robot–robot pair and every robot–anchor pair, ordered lexicographically by (a, b)
//! with a < b. Anchor–anchor pairs are left out: both ends are known exactly, so H has no
//! non-zero column and the link carries no information about any robot.

use nalgebra::Vector2;

use crate::belief::{Role, TeamBelief};
use crate::cancel::{Cancel, Interrupted};
use crate::link::{self, LinkQuery, Method, NodeBelief};
use crate::measurement::{LinkJacobian, MeasurementModel};
use crate::world::{self, LinkModel, Workspace};

/// The seed of the line-of-sight draws of every closed-form method: link `index` uses
/// `link_seed(SIGHT_SEED, index)`, the same under every joint action (common random numbers).
const SIGHT_SEED: u64 = 0x5349_4748_5421;

/// A possible link: `a` is a robot, `b > a` a robot or an anchor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkSpec {
    /// The robot end, `0..n`.
    pub a: usize,
    /// The other end, `b > a`: a robot `< n` or an anchor `n..n+o`.
    pub b: usize,
}

/// All possible links of a team of `robots` robots and `anchors` anchors, in order.
pub fn possible_links(robots: usize, anchors: usize) -> Vec<LinkSpec> {
    let mut out = Vec::with_capacity(robots * (robots - robots.min(1)) / 2 + robots * anchors);
    for a in 0..robots {
        for b in (a + 1)..(robots + anchors) {
            out.push(LinkSpec { a, b });
        }
    }
    out
}

/// One link under one joint action: P(connected), predicted mean distance, and the
/// measurement Jacobian linearised at the predicted means (eqs. 24–25).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkOutcome {
    /// P(connected) in [0, 1] (0 or 1 for [`Method::MeanDistance`]).
    pub probability: f64,
    /// Distance between the predicted means, ‖μ_a⁺ − μ_b⁺‖ (m).
    pub mean_distance: f64,
    /// The measurement Jacobian at the predicted means (eq. 24/25).
    pub jacobian: LinkJacobian,
}

/// Predicts links under joint actions, caching per (link, action of a, action of b): a
/// link only depends on its two ends' moves, so a joint-action search re-predicts little.
/// Between two followers with the same action list it depends only on the difference of
/// their moves (the relative position's mean moves by u_a − u_b, its covariance not at all),
/// so pairs of actions with the same difference share one prediction: with the paper's five
/// actions, 13 of 25. (Under line of sight the absolute positions matter: no sharing.)
/// Each follower has its own action list (its feasible moves); link l's slots are the
/// k_a × k_b pairs of its ends' actions (1 for a leader's or an anchor's end).
pub struct LinkPredictor<'a> {
    team: &'a TeamBelief,
    model: MeasurementModel,
    /// Per node (robots, then anchors), its range; a link's is the smaller of its ends'.
    ranges: Vec<f64>,
    method: Method,
    independent: bool,
    /// Per follower slot, its actions.
    actions: Vec<Vec<Vector2<f64>>>,
    /// Where obstacles block links (line of sight); `None`: disk links.
    sight: Option<&'a Workspace>,
    /// Robot → index among the followers.
    follower_slot: Vec<Option<usize>>,
    links: Vec<LinkSpec>,
    /// Per link, the follower slots of its two ends (`None`: a leader or an anchor, whose
    /// move does not depend on the joint action).
    ends: Vec<(Option<usize>, Option<usize>)>,
    /// Per link, its first cache slot and the number of actions of its `b` end (1 if fixed).
    offsets: Vec<usize>,
    widths: Vec<usize>,
    /// Per link between two followers with the same action list, that list's group.
    shared: Vec<Option<usize>>,
    /// Per group of identical action lists: action pair (i·k + j) → the first pair with the
    /// same difference of moves.
    same_difference: Vec<Vec<usize>>,
    /// Slot (link × action pair) → index into `outcomes`, or [`EMPTY`]: 4 bytes per slot to
    /// initialise instead of a whole outcome (a plan fills a few tens of its slots).
    cache: Vec<u32>,
    outcomes: Vec<LinkOutcome>,
    /// Every link's Jacobian and probability under the last joint action asked for
    /// ([`Self::joint_outcomes`]), reused from call to call.
    jacobians: Vec<LinkJacobian>,
    probabilities: Vec<f64>,
}

/// A cache slot not predicted yet.
const EMPTY: u32 = u32::MAX;

/// A link's cache slot under a joint action, with the action pair it was keyed by.
#[derive(Clone, Copy)]
struct Place {
    slot: usize,
    /// Index into the link's k_a × k_b action pairs (same group: the pair's representative).
    pair: usize,
}

impl<'a> LinkPredictor<'a> {
    /// A predictor for the possible links of `team` with range ρ = `range` (m), `model` and
    /// `method`; `actions` is every follower's action set, and `independent` ignores the
    /// cross-covariances (the paper's assumption).
    pub fn new(
        team: &'a TeamBelief,
        model: MeasurementModel,
        range: f64,
        method: Method,
        independent: bool,
        actions: &'a [Vector2<f64>],
    ) -> Self {
        let followers = team.followers().count();
        let ranges = vec![range; team.robot_count() + team.anchors.len()];
        Self::in_world(
            team,
            model,
            ranges,
            method,
            independent,
            vec![actions.to_vec(); followers],
            None,
        )
    }

    /// A predictor with per-node ranges (robots, then anchors), per-follower action lists
    /// (robot order) and, with `sight`, links that need line of sight in that workspace.
    pub fn in_world(
        team: &'a TeamBelief,
        model: MeasurementModel,
        ranges: Vec<f64>,
        method: Method,
        independent: bool,
        actions: Vec<Vec<Vector2<f64>>>,
        sight: Option<&'a Workspace>,
    ) -> Self {
        let mut next = 0;
        let follower_slot: Vec<Option<usize>> = team
            .robots
            .iter()
            .map(|r| {
                (r.role == Role::Follower).then(|| {
                    next += 1;
                    next - 1
                })
            })
            .collect();
        let links = possible_links(team.robot_count(), team.anchors.len());
        let slot_of = |node: usize| follower_slot.get(node).copied().flatten();
        let ends: Vec<_> = links.iter().map(|l| (slot_of(l.a), slot_of(l.b))).collect();
        // Followers with identical action lists form a group (all of them without a map).
        let mut lists: Vec<&[Vector2<f64>]> = Vec::new();
        let group: Vec<usize> = actions
            .iter()
            .map(|list| {
                lists
                    .iter()
                    .position(|l| *l == &list[..])
                    .unwrap_or_else(|| {
                        lists.push(list);
                        lists.len() - 1
                    })
            })
            .collect();
        let same_difference = lists
            .iter()
            .map(|list| same_difference(list, sight.is_some()))
            .collect();
        let count = |slot: Option<usize>| slot.map_or(1, |f| actions[f].len());
        let mut offsets = Vec::with_capacity(links.len());
        let mut widths = Vec::with_capacity(links.len());
        let mut slots = 0;
        for &(a, b) in &ends {
            offsets.push(slots);
            widths.push(count(b));
            slots += count(a) * count(b);
        }
        let shared = ends
            .iter()
            .map(|&(a, b)| match (a, b) {
                (Some(a), Some(b)) if group[a] == group[b] => Some(group[a]),
                _ => None,
            })
            .collect();
        Self {
            team,
            model,
            ranges,
            method,
            independent,
            actions,
            sight,
            follower_slot,
            links,
            ends,
            offsets,
            widths,
            shared,
            same_difference,
            cache: vec![EMPTY; slots],
            outcomes: Vec::new(),
            jacobians: Vec::new(),
            probabilities: Vec::new(),
        }
    }

    /// The possible links, in [`possible_links`] order: link `index` of the other methods.
    pub fn links(&self) -> &[LinkSpec] {
        &self.links
    }

    /// Robot `i`'s move under `joint` (one action index per follower, in robot order).
    pub fn control(&self, i: usize, joint: &[usize]) -> Vector2<f64> {
        match self.follower_slot[i] {
            Some(f) => self.actions[f][joint[f]],
            None => self.team.robots[i].control,
        }
    }

    /// Link `index` under `joint`.
    pub fn outcome(&mut self, index: usize, joint: &[usize]) -> LinkOutcome {
        let place = self.place(index, joint);
        match self.cached(place.slot) {
            Some(hit) => hit,
            None => self.fill(index, joint, place),
        }
    }

    fn cached(&self, slot: usize) -> Option<LinkOutcome> {
        let at = self.cache[slot];
        (at != EMPTY).then(|| self.outcomes[at as usize])
    }

    /// Every link's Jacobian and probability under `joint`, in link order (buffers owned by the
    /// predictor: a search asks for thousands of joint actions).
    pub fn joint_outcomes(
        &mut self,
        joint: &[usize],
        cancel: &Cancel,
    ) -> Result<(&[LinkJacobian], &[f64]), Interrupted> {
        let mut jacobians = std::mem::take(&mut self.jacobians);
        let mut probabilities = std::mem::take(&mut self.probabilities);
        jacobians.clear();
        probabilities.clear();
        let result = self.each_outcome(joint, cancel, |outcome| {
            jacobians.push(outcome.jacobian);
            probabilities.push(outcome.probability);
        });
        self.jacobians = jacobians;
        self.probabilities = probabilities;
        result.map(|()| (&self.jacobians[..], &self.probabilities[..]))
    }

    /// Every link's probability under `joint`, in link order: [`Self::joint_outcomes`]
    /// without the Jacobians, for a caller whose state costs do not depend on the action.
    pub fn joint_probabilities(
        &mut self,
        joint: &[usize],
        cancel: &Cancel,
    ) -> Result<&[f64], Interrupted> {
        let mut probabilities = std::mem::take(&mut self.probabilities);
        probabilities.clear();
        let result = self.each_outcome(joint, cancel, |outcome| {
            probabilities.push(outcome.probability)
        });
        self.probabilities = probabilities;
        result.map(|()| &self.probabilities[..])
    }

    /// `visit`s every link's outcome under `joint`, in link order, by reference (no copy of a
    /// cached one), checking `cancel` before a Monte Carlo prediction that is not cached yet:
    /// one can take seconds. The closed-form methods take a microsecond or two per link, less
    /// than the clock read; the search checks once per joint action anyway.
    fn each_outcome(
        &mut self,
        joint: &[usize],
        cancel: &Cancel,
        mut visit: impl FnMut(&LinkOutcome),
    ) -> Result<(), Interrupted> {
        for index in 0..self.links.len() {
            let place = self.place(index, joint);
            match self.cache[place.slot] {
                EMPTY => {
                    if matches!(self.method, Method::MonteCarlo { .. }) {
                        cancel.check()?;
                    }
                    visit(&self.fill(index, joint, place));
                }
                at => visit(&self.outcomes[at as usize]),
            }
        }
        Ok(())
    }

    /// Where link `index` under `joint` is cached.
    fn place(&self, index: usize, joint: &[usize]) -> Place {
        let (a, b) = self.ends[index];
        let action = |slot: Option<usize>| slot.map_or(0, |f| joint[f]);
        let mut pair = action(a) * self.widths[index] + action(b);
        if let Some(group) = self.shared[index] {
            pair = self.same_difference[group][pair];
        }
        Place {
            slot: self.offsets[index] + pair,
            pair,
        }
    }

    /// Predicts link `index` under `joint` and caches it at `place`.
    fn fill(&mut self, index: usize, joint: &[usize], place: Place) -> LinkOutcome {
        let spec = self.links[index];
        let k = self.widths[index];
        let Place { slot, pair } = place;
        let (control_a, control_b) = match self.ends[index] {
            // The pair may be a representative (same group): it indexes the same list at
            // both ends.
            (Some(fa), Some(fb)) => (self.actions[fa][pair / k], self.actions[fb][pair % k]),
            _ => (
                self.control(spec.a, joint),
                self.node_control(spec.b, joint),
            ),
        };
        let fresh = self.predict(index, spec, control_a, control_b);
        // Past u32 indices (links × k² slots of that size could not be allocated anyway)
        // the outcome is simply not cached.
        if let Ok(at) = u32::try_from(self.outcomes.len())
            && at != EMPTY
        {
            self.cache[slot] = at;
            self.outcomes.push(fresh);
        }
        fresh
    }

    /// The move of node `node` (zero for an anchor).
    fn node_control(&self, node: usize, joint: &[usize]) -> Vector2<f64> {
        if node < self.team.robot_count() {
            self.control(node, joint)
        } else {
            Vector2::zeros()
        }
    }

    fn node_belief(&self, node: usize, control: Vector2<f64>) -> NodeBelief {
        let n = self.team.robot_count();
        if node >= n {
            return NodeBelief::fixed(self.team.anchors[node - n].position);
        }
        NodeBelief {
            mean: self.team.position(node),
            covariance: self.team.block(node, node),
            control,
            motion_noise: self.team.robots[node].motion_noise,
        }
    }

    fn predict(
        &self,
        index: usize,
        spec: LinkSpec,
        control_a: Vector2<f64>,
        control_b: Vector2<f64>,
    ) -> LinkOutcome {
        let n = self.team.robot_count();
        let a = self.node_belief(spec.a, control_a);
        let b = self.node_belief(spec.b, control_b);
        // Cross-covariance Cov(p_a, p_b) from the joint belief (default); anchors have none.
        let cross = (spec.b < n && !self.independent).then(|| self.team.block(spec.a, spec.b));
        let query = LinkQuery {
            a,
            b,
            cross_covariance: cross,
            range: self.ranges[spec.a].min(self.ranges[spec.b]),
        };
        // Monte Carlo: one stream per link index, the same under every joint action
        // (common random numbers across the candidates being compared).
        let method = match self.method {
            Method::MonteCarlo { samples, seed } => Method::MonteCarlo {
                samples,
                seed: link::link_seed(seed, index as u64),
            },
            other => other,
        };
        let prediction = match self.sight {
            None => link::predict(&query, method),
            Some(workspace) => world::predict_in(
                &query,
                workspace,
                LinkModel::LineOfSight,
                method,
                link::link_seed(SIGHT_SEED, index as u64),
            ),
        };
        let jacobian = self.model.jacobian(
            spec.a,
            (spec.b < n).then_some(spec.b),
            a.predicted_mean(),
            b.predicted_mean(),
        );
        LinkOutcome {
            probability: prediction.probability,
            mean_distance: prediction.mean_distance,
            jacobian,
        }
    }
}

/// Action pair (i·k + j) → the first pair with the same difference of moves, or itself when
/// `absolute` (line of sight depends on where both ends are, not only on their difference).
fn same_difference(actions: &[Vector2<f64>], absolute: bool) -> Vec<usize> {
    let k = actions.len();
    if absolute {
        return (0..k * k).collect();
    }
    // The k² differences once, then a scan for each pair's first equal one (recomputing
    // them in the scan took two integer divisions per candidate: 1.5 % of a paper-team
    // plan's instructions).
    let differences: Vec<Vector2<f64>> = (0..k * k)
        .map(|pair| actions[pair / k] - actions[pair % k])
        .collect();
    differences
        .iter()
        .enumerate()
        .map(|(pair, difference)| {
            differences[..pair]
                .iter()
                .position(|earlier| earlier == difference)
                .unwrap_or(pair)
        })
        .collect()
}
