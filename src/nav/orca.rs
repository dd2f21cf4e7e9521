//! ORCA (optimal reciprocal collision avoidance): a faithful f64 port of the RVO2 library
//! (version 2.0.x, the code that PyPI's `pyrvo` 0.4.3 wraps).
//!
//! ORCA is from van den Berg, Guy, Lin and Manocha, "Reciprocal n-body collision avoidance"
//! (ISRR 2009). Each agent turns every neighbouring agent and obstacle edge into one half-plane
//! of permitted velocities ("ORCA line"), then picks the permitted velocity closest to its
//! preferred one with a 2-D incremental linear program; if the half-planes leave nothing inside
//! the max-speed disc it falls back to the 3-D program that minimises the largest penetration of
//! the agent half-planes while keeping the obstacle half-planes hard.
//!
//! Entry points:
//! - [`compute_orca_velocity`]: the pure form for one agent (the robot) against observed agents
//!   (e.g. detected people) and obstacle edges (e.g. [`obstacle_edges_from_polygon`]).
//! - [`OrcaSimulator`]: RVO2's `RVOSimulator` (add agents and polygon obstacles,
//!   [`OrcaSimulator::process_obstacles`], set preferred velocities, [`OrcaSimulator::step`]).
//!   Both use the same half-plane and linear-program code.
//! - [`AgentParams`]: the per-agent parameters of RVO2's `setAgentDefaults`, as a config struct.
//!
//! Frames and units: any fixed planar frame (REP-103 `map`/`odom` in this project); positions in
//! meters, velocities in m/s, times in seconds. A half-plane permits velocities on the *left* of
//! its directed [`OrcaLine`], as in RVO2.
//!
//! # Fidelity to RVO2
//! - Half-planes for obstacles (collision with a vertex or the segment, oblique views where one
//!   vertex defines the velocity obstacle, legs, "foreign" legs, cut-off circles and cut-off
//!   line, the already-covered test) and for agents (no-collision: cut-off circle or legs;
//!   collision: cut-off circle of one time step), `linearProgram1/2/3` with `RVO_EPSILON`
//!   and the `directionOpt` mode, follow RVO2 branch by branch, with the same comparisons
//!   (strict vs. non-strict) and the same order of lines.
//! - Obstacle neighbours come from a port of RVO2's obstacle k-d tree, including its splitting
//!   of edges that straddle a splitting line: split points become extra (convex) vertices and
//!   change the half-planes, so they are required for equal results, and the tree's traversal
//!   order decides the order of equally distant edges (common: two edges sharing the nearest
//!   vertex), which the already-covered test depends on.
//! - Agent neighbours are found by brute force instead of RVO2's agent k-d tree: every other
//!   agent in id order is offered to RVO2's own insertion rule (keep the `max_neighbors` closest
//!   with squared distance strictly below `neighbor_dist²`, sorted, the range shrinking to the
//!   farthest kept one once the list is full). That yields RVO2's neighbour list exactly
//!   whenever squared distances are distinct, and always when there are at most 10 agents (RVO2's
//!   tree is then a single leaf visited in id order). With exact ties among more than 10 agents,
//!   the order of the tied entries (and, at the `max_neighbors` boundary, which of them is kept)
//!   may differ. Cost: O(n²) distance computations per step, ~2500 for 50 agents, which is
//!   negligible next to the linear programs; use a spatial index beyond a few hundred agents.
//! - RVO2 computes in `f32`; this port uses `f64` throughout. On the crossing reference scenario
//!   (`tests/orca_reference.rs`, 8 agents, 3 obstacles, 200 steps), one step from RVO2's recorded
//!   state differs by at most 5.3e-7 m in position and 4.1e-6 m/s in velocity, with identical
//!   neighbour sets and ORCA line counts (neighbour order differs only among float-tied
//!   distances). Running freely, the trajectories stay within 1e-5 m for 120 steps; once the
//!   crowd presses against the obstacles the rounding differences get amplified, up to 7.5e-4 m
//!   by step 200.
//! - Departure: where RVO2 would produce a non-finite velocity (it normalises a zero vector when
//!   the velocity sits exactly on a cut-off centre, or reads a degenerate linear program), this
//!   port returns a zero velocity (stop) so a robot is never commanded NaN. This never triggers on
//!   non-degenerate input and so does not affect reference agreement.
//! - Not ported: `queryVisibility`, obstacle removal, OpenMP.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::config::{check_count, check_positive, check_range, ConfigError};
use crate::nav::geom::Vector2;

/// RVO2's "sufficiently small positive number" (`RVO_EPSILON = 0.00001`), used for the
/// parallel-lines tests in the linear programs, the already-covered test and obstacle-tree
/// classification.
pub const RVO_EPSILON: f64 = 0.00001;

/// Per-agent ORCA parameters (RVO2's `setAgentDefaults` / `addAgent` arguments).
///
/// The defaults are the DPoom ORCA baseline robot agent (`gazebo_orca.py`: radius 0.15 m,
/// max speed 0.25 m/s, neighbour distance 15 m, 10 neighbours, both horizons 2 s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgentParams {
    /// Centre-to-centre distance within which other agents are considered, meters.
    pub neighbor_dist_m: f64,
    /// How many of the closest agents are considered (0 ignores agents entirely).
    pub max_neighbors: usize,
    /// Time horizon for agent-agent avoidance, seconds (larger = reacts earlier, more timid).
    pub time_horizon_s: f64,
    /// Time horizon for agent-obstacle avoidance, seconds.
    pub time_horizon_obst_s: f64,
    /// Radius of the agent's disc, meters.
    pub radius_m: f64,
    /// Maximum speed, m/s (the linear program's disc).
    pub max_speed_mps: f64,
}

impl Default for AgentParams {
    fn default() -> Self {
        Self {
            neighbor_dist_m: 15.0,
            max_neighbors: 10,
            time_horizon_s: 2.0,
            time_horizon_obst_s: 2.0,
            radius_m: 0.15,
            max_speed_mps: 0.25,
        }
    }
}

impl AgentParams {
    /// RVO2's argument order: `(neighborDist, maxNeighbors, timeHorizon, timeHorizonObst,
    /// radius, maxSpeed)`.
    pub fn new(
        neighbor_dist_m: f64,
        max_neighbors: usize,
        time_horizon_s: f64,
        time_horizon_obst_s: f64,
        radius_m: f64,
        max_speed_mps: f64,
    ) -> Self {
        Self {
            neighbor_dist_m,
            max_neighbors,
            time_horizon_s,
            time_horizon_obst_s,
            radius_m,
            max_speed_mps,
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("orca.neighbor_dist_m", self.neighbor_dist_m, 0.0, 1.0e4)?;
        check_count("orca.max_neighbors", self.max_neighbors, 0, 10_000)?;
        check_positive("orca.time_horizon_s", self.time_horizon_s)?;
        check_positive("orca.time_horizon_obst_s", self.time_horizon_obst_s)?;
        check_range("orca.radius_m", self.radius_m, 0.0, 100.0)?;
        check_range("orca.max_speed_mps", self.max_speed_mps, 0.0, 100.0)?;
        Ok(())
    }
}

/// What one agent knows about another: where it is, how it moves, how big it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentState {
    pub position: Vector2<f64>,
    pub velocity: Vector2<f64>,
    pub radius_m: f64,
}

/// The agent whose new velocity is computed: its state, its preferred velocity and parameters
/// (its own radius is `params.radius_m`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrcaAgent {
    pub position: Vector2<f64>,
    pub velocity: Vector2<f64>,
    pub pref_velocity: Vector2<f64>,
    pub params: AgentParams,
}

impl OrcaAgent {
    /// This agent as seen by others.
    pub fn state(&self) -> AgentState {
        AgentState {
            position: self.position,
            velocity: self.velocity,
            radius_m: self.params.radius_m,
        }
    }
}

/// A directed line in velocity space; velocities on its left (`det(direction, v - point) >= 0`)
/// are permitted. `direction` has unit length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrcaLine {
    pub point: Vector2<f64>,
    pub direction: Vector2<f64>,
}

/// One end of an obstacle edge, with the data ORCA needs about it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeVertex {
    pub point: Vector2<f64>,
    /// Unit direction of the edge that *starts* at this vertex.
    pub direction: Vector2<f64>,
    /// Whether the polygon is convex at this vertex (RVO2's `isConvex_`).
    pub is_convex: bool,
}

/// An obstacle edge from `start` to `end`, with the obstacle on its left (polygons are
/// counter-clockwise), plus the direction of the edge ending at `start` (RVO2's
/// `prevObstacle_->unitDir_`), which the leg tests need.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstacleEdge {
    pub start: EdgeVertex,
    pub end: EdgeVertex,
    pub prev_direction: Vector2<f64>,
}

/// Errors from building obstacles or addressing the simulator.
#[derive(Debug, Error)]
pub enum OrcaError {
    #[error("obstacle polygon has {count} vertices; at least 2 are needed")]
    TooFewVertices { count: usize },
    #[error("obstacle vertex {index} = ({x}, {y}) is not finite")]
    NonFiniteVertex { index: usize, x: f64, y: f64 },
    #[error("obstacle vertices {index} and {next} coincide at ({x}, {y}); edges need a length")]
    ZeroLengthEdge { index: usize, next: usize, x: f64, y: f64 },
    #[error("no agent with id {id}; the simulator has {count} agents")]
    UnknownAgent { id: usize, count: usize },
    #[error("{what} = ({x}, {y}) is not finite")]
    NonFiniteVector { what: &'static str, x: f64, y: f64 },
    #[error("time step {value} s must be a positive finite number")]
    InvalidTimeStep { value: f64 },
    #[error("invalid ORCA agent parameters: {0}")]
    InvalidParams(#[from] ConfigError),
}

/// 2-D cross product (RVO2's `det`).
fn det(a: Vector2<f64>, b: Vector2<f64>) -> f64 {
    a.x * b.y - a.y * b.x
}

/// Signed area test: positive when `c` lies left of the line `a -> b` (RVO2's `leftOf`).
fn left_of(a: Vector2<f64>, b: Vector2<f64>, c: Vector2<f64>) -> f64 {
    det(a - c, b - a)
}

/// Squared distance from `c` to the segment `a b` (RVO2's `distSqPointLineSegment`).
fn dist_sq_point_segment(a: Vector2<f64>, b: Vector2<f64>, c: Vector2<f64>) -> f64 {
    let r = (c - a).dot(&(b - a)) / (b - a).norm_squared();
    if r < 0.0 {
        (c - a).norm_squared()
    } else if r > 1.0 {
        (c - b).norm_squared()
    } else {
        (c - (a + r * (b - a))).norm_squared()
    }
}

/// Rotates 90° counter-clockwise.
fn perp_left(v: Vector2<f64>) -> Vector2<f64> {
    Vector2::new(-v.y, v.x)
}

/// Rotates 90° clockwise.
fn perp_right(v: Vector2<f64>) -> Vector2<f64> {
    Vector2::new(v.y, -v.x)
}

/// Direction of the left tangent ("leg") from the agent to a disc of radius `r` centred at
/// `rel` (relative position), for `|rel| > r`: `rel` rotated left by the tangent angle.
fn left_leg(rel: Vector2<f64>, r: f64) -> Vector2<f64> {
    let dist_sq = rel.norm_squared();
    let leg = (dist_sq - r * r).sqrt();
    Vector2::new(rel.x * leg - rel.y * r, rel.x * r + rel.y * leg) / dist_sq
}

/// The right tangent, mirror image of [`left_leg`].
fn right_leg(rel: Vector2<f64>, r: f64) -> Vector2<f64> {
    let dist_sq = rel.norm_squared();
    let leg = (dist_sq - r * r).sqrt();
    Vector2::new(rel.x * leg + rel.y * r, -rel.x * r + rel.y * leg) / dist_sq
}

/// Builds the edges of one polygon (counter-clockwise vertices, as RVO2's `addObstacle`; two
/// vertices make a two-sided segment) for [`compute_orca_velocity`]. No k-d tree splitting
/// happens here, so edges are exactly the polygon's.
pub fn obstacle_edges_from_polygon(vertices: &[Vector2<f64>]) -> Result<Vec<ObstacleEdge>, OrcaError> {
    let polygon = polygon_vertices(vertices)?;
    let n = polygon.len();
    Ok((0..n)
        .map(|i| ObstacleEdge {
            start: polygon[i],
            end: polygon[(i + 1) % n],
            prev_direction: polygon[(i + n - 1) % n].direction,
        })
        .collect())
}

/// Validates a polygon and computes each vertex's outgoing direction and convexity exactly as
/// RVO2's `addObstacle`.
fn polygon_vertices(vertices: &[Vector2<f64>]) -> Result<Vec<EdgeVertex>, OrcaError> {
    let n = vertices.len();
    if n < 2 {
        return Err(OrcaError::TooFewVertices { count: n });
    }
    for (index, v) in vertices.iter().enumerate() {
        if !(v.x.is_finite() && v.y.is_finite()) {
            return Err(OrcaError::NonFiniteVertex { index, x: v.x, y: v.y });
        }
    }
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let next = (i + 1) % n;
        let prev = (i + n - 1) % n;
        let edge = vertices[next] - vertices[i];
        if edge.norm_squared() == 0.0 {
            return Err(OrcaError::ZeroLengthEdge {
                index: i,
                next,
                x: vertices[i].x,
                y: vertices[i].y,
            });
        }
        // A segment is convex at both ends; otherwise a vertex is convex when the turn
        // prev -> this -> next is to the left (or straight).
        let is_convex = n == 2 || left_of(vertices[prev], vertices[i], vertices[next]) >= 0.0;
        out.push(EdgeVertex {
            point: vertices[i],
            direction: edge.normalize(),
            is_convex,
        });
    }
    Ok(out)
}

/// Inserts `(dist_sq, item)` into a list kept sorted by distance, after any equal entries
/// (RVO2's insertion loops use a strict `<`). With `cap = Some(k)` and a full list the
/// farthest entry is overwritten and the returned range shrinks to the new farthest distance,
/// as in RVO2's `insertAgentNeighbor`.
fn insert_sorted<T: Copy>(list: &mut Vec<(f64, T)>, dist_sq: f64, item: T, cap: Option<usize>) -> Option<f64> {
    if cap.is_none_or(|k| list.len() < k) {
        list.push((dist_sq, item));
    }
    let mut i = list.len() - 1;
    while i != 0 && dist_sq < list[i - 1].0 {
        list[i] = list[i - 1];
        i -= 1;
    }
    list[i] = (dist_sq, item);
    match cap {
        Some(k) if list.len() == k => list.last().map(|e| e.0),
        _ => None,
    }
}

/// Selects agent neighbours by RVO2's rule from `candidates` (offered in slice order); returns
/// indices into `candidates`, closest first. `skip` is the agent's own index, if present.
fn select_agent_neighbors(
    position: Vector2<f64>,
    params: &AgentParams,
    candidates: impl Iterator<Item = Vector2<f64>>,
    skip: Option<usize>,
    out: &mut Vec<(f64, usize)>,
) {
    out.clear();
    if params.max_neighbors == 0 {
        return;
    }
    let mut range_sq = params.neighbor_dist_m * params.neighbor_dist_m;
    for (j, other) in candidates.enumerate() {
        if Some(j) == skip {
            continue;
        }
        let dist_sq = (position - other).norm_squared();
        if dist_sq < range_sq {
            if let Some(r) = insert_sorted(out, dist_sq, j, Some(params.max_neighbors)) {
                range_sq = r;
            }
        }
    }
}

/// Squared range within which obstacle edges matter: what the agent can cover at full speed
/// within the obstacle horizon, plus its radius.
fn obstacle_range_sq(params: &AgentParams) -> f64 {
    let range = params.time_horizon_obst_s * params.max_speed_mps + params.radius_m;
    range * range
}

/// The pure form of ORCA for one agent: the new velocity of `agent` given the other agents it
/// observes and the obstacle edges around it, for a control period of `time_step_s` (used only
/// when already in collision with an agent).
///
/// Neighbours are selected as RVO2 does: agents within `neighbor_dist_m` (the `max_neighbors`
/// closest), obstacle edges that face the agent (it is on their right, outside side) within
/// `time_horizon_obst_s * max_speed_mps + radius_m`, each sorted by distance; ties keep slice
/// order. `neighbours` must not contain the agent itself.
pub fn compute_orca_velocity(
    agent: &OrcaAgent,
    neighbours: &[AgentState],
    obstacles: &[ObstacleEdge],
    time_step_s: f64,
) -> Vector2<f64> {
    let mut agent_sel = Vec::new();
    select_agent_neighbors(
        agent.position,
        &agent.params,
        neighbours.iter().map(|n| n.position),
        None,
        &mut agent_sel,
    );
    let agent_nbrs: Vec<AgentState> = agent_sel.iter().map(|&(_, j)| neighbours[j]).collect();

    let range_sq = obstacle_range_sq(&agent.params);
    let mut obst_sel: Vec<(f64, usize)> = Vec::new();
    for (j, e) in obstacles.iter().enumerate() {
        if left_of(e.start.point, e.end.point, agent.position) < 0.0 {
            let dist_sq = dist_sq_point_segment(e.start.point, e.end.point, agent.position);
            if dist_sq < range_sq {
                insert_sorted(&mut obst_sel, dist_sq, j, None);
            }
        }
    }
    let obst_nbrs: Vec<ObstacleEdge> = obst_sel.iter().map(|&(_, j)| obstacles[j]).collect();

    let mut lines = Vec::new();
    orca_velocity(agent, &agent_nbrs, &obst_nbrs, time_step_s, &mut lines)
}

/// Builds the ORCA lines of `agent` against already selected and sorted neighbours into
/// `lines` (obstacle lines first) and solves for the new velocity. Shared by
/// [`compute_orca_velocity`] and [`OrcaSimulator::step`].
fn orca_velocity(
    agent: &OrcaAgent,
    agent_nbrs: &[AgentState],
    obst_nbrs: &[ObstacleEdge],
    time_step_s: f64,
    lines: &mut Vec<OrcaLine>,
) -> Vector2<f64> {
    lines.clear();
    for edge in obst_nbrs {
        if let Some(line) = obstacle_line(agent, edge, lines) {
            lines.push(line);
        }
    }
    let num_obst_lines = lines.len();
    for other in agent_nbrs {
        lines.push(agent_line(agent, other, time_step_s));
    }

    let max_speed = agent.params.max_speed_mps;
    let (mut result, line_fail) = linear_program2(lines, max_speed, agent.pref_velocity, false);
    if line_fail < lines.len() {
        result = linear_program3(lines, num_obst_lines, line_fail, max_speed, result);
    }
    if result.x.is_finite() && result.y.is_finite() {
        result
    } else {
        Vector2::zeros()
    }
}

/// The ORCA half-plane induced by one obstacle edge, or `None` when the edge adds no
/// constraint (already covered by earlier lines, a non-convex vertex, or a "foreign" leg).
/// Follows RVO2's `computeNewVelocity` obstacle loop branch by branch.
fn obstacle_line(agent: &OrcaAgent, edge: &ObstacleEdge, lines: &[OrcaLine]) -> Option<OrcaLine> {
    let inv_th = 1.0 / agent.params.time_horizon_obst_s;
    let radius = agent.params.radius_m;
    let pos = agent.position;
    let vel = agent.velocity;

    let rel1 = edge.start.point - pos;
    let rel2 = edge.end.point - pos;

    // Skip the edge when both of its (horizon-scaled) endpoints lie, with the agent's
    // radius, on the permitted side of an earlier line: its velocity obstacle is covered.
    let covered = lines.iter().any(|l| {
        det(inv_th * rel1 - l.point, l.direction) - inv_th * radius >= -RVO_EPSILON
            && det(inv_th * rel2 - l.point, l.direction) - inv_th * radius >= -RVO_EPSILON
    });
    if covered {
        return None;
    }

    let dist_sq1 = rel1.norm_squared();
    let dist_sq2 = rel2.norm_squared();
    let radius_sq = radius * radius;
    let obstacle_vector = edge.end.point - edge.start.point;
    let s = (-rel1).dot(&obstacle_vector) / obstacle_vector.norm_squared();
    let dist_sq_line = (-rel1 - s * obstacle_vector).norm_squared();

    // Already colliding: forbid any velocity towards the vertex or the segment.
    if s < 0.0 && dist_sq1 <= radius_sq {
        return edge.start.is_convex.then(|| OrcaLine {
            point: Vector2::zeros(),
            direction: perp_left(rel1).normalize(),
        });
    }
    if s > 1.0 && dist_sq2 <= radius_sq {
        // The next edge takes care of this vertex unless the agent is on its outer side.
        let own = edge.end.is_convex && det(rel2, edge.end.direction) >= 0.0;
        return own.then(|| OrcaLine {
            point: Vector2::zeros(),
            direction: perp_left(rel2).normalize(),
        });
    }
    if (0.0..=1.0).contains(&s) && dist_sq_line <= radius_sq {
        return Some(OrcaLine {
            point: Vector2::zeros(),
            direction: -edge.start.direction,
        });
    }

    // No collision. `left`/`right` are the vertices whose cut-off circles bound the velocity
    // obstacle; viewed obliquely a single vertex defines it. `left_neighbor_dir` is the
    // direction of the edge ending at `left`.
    let (left, right, left_neighbor_dir, single, mut left_leg_dir, mut right_leg_dir);
    if s < 0.0 && dist_sq_line <= radius_sq {
        // Obliquely viewed so that the start vertex defines the velocity obstacle.
        if !edge.start.is_convex {
            return None;
        }
        (left, right, left_neighbor_dir, single) = (edge.start, edge.start, edge.prev_direction, true);
        left_leg_dir = left_leg(rel1, radius);
        right_leg_dir = right_leg(rel1, radius);
    } else if s > 1.0 && dist_sq_line <= radius_sq {
        // Obliquely viewed so that the end vertex defines the velocity obstacle.
        if !edge.end.is_convex {
            return None;
        }
        (left, right, left_neighbor_dir, single) = (edge.end, edge.end, edge.start.direction, true);
        left_leg_dir = left_leg(rel2, radius);
        right_leg_dir = right_leg(rel2, radius);
    } else {
        (left, right, left_neighbor_dir, single) = (edge.start, edge.end, edge.prev_direction, false);
        // A leg at a non-convex vertex extends the cut-off line instead.
        left_leg_dir = if edge.start.is_convex {
            left_leg(rel1, radius)
        } else {
            -edge.start.direction
        };
        right_leg_dir = if edge.end.is_convex {
            right_leg(rel2, radius)
        } else {
            edge.start.direction
        };
    }

    // A leg at a convex vertex must not point into the neighbouring edge; if it would, use
    // that edge's direction and mark the leg foreign (projection on it adds no constraint).
    let mut left_foreign = false;
    let mut right_foreign = false;
    if left.is_convex && det(left_leg_dir, -left_neighbor_dir) >= 0.0 {
        left_leg_dir = -left_neighbor_dir;
        left_foreign = true;
    }
    if right.is_convex && det(right_leg_dir, right.direction) <= 0.0 {
        right_leg_dir = right.direction;
        right_foreign = true;
    }

    // Cut-off centres, and where the current velocity projects onto the cut-off segment and
    // the legs.
    let left_cutoff = inv_th * (left.point - pos);
    let right_cutoff = inv_th * (right.point - pos);
    let cutoff_vec = right_cutoff - left_cutoff;
    let t = if single {
        0.5
    } else {
        (vel - left_cutoff).dot(&cutoff_vec) / cutoff_vec.norm_squared()
    };
    let t_left = (vel - left_cutoff).dot(&left_leg_dir);
    let t_right = (vel - right_cutoff).dot(&right_leg_dir);

    if (t < 0.0 && t_left < 0.0) || (single && t_left < 0.0 && t_right < 0.0) {
        // Project on the left cut-off circle.
        let unit_w = (vel - left_cutoff).normalize();
        return Some(OrcaLine {
            direction: perp_right(unit_w),
            point: left_cutoff + radius * inv_th * unit_w,
        });
    }
    if t > 1.0 && t_right < 0.0 {
        // Project on the right cut-off circle.
        let unit_w = (vel - right_cutoff).normalize();
        return Some(OrcaLine {
            direction: perp_right(unit_w),
            point: right_cutoff + radius * inv_th * unit_w,
        });
    }

    // Project on the cut-off line, the left leg or the right leg, whichever is closest.
    // Written as RVO2 does: unlike `!(0.0..=1.0).contains(&t)` it is false for a NaN `t`.
    #[allow(clippy::manual_range_contains)]
    let dist_sq_cutoff = if t < 0.0 || t > 1.0 || single {
        f64::INFINITY
    } else {
        (vel - (left_cutoff + t * cutoff_vec)).norm_squared()
    };
    let dist_sq_left = if t_left < 0.0 {
        f64::INFINITY
    } else {
        (vel - (left_cutoff + t_left * left_leg_dir)).norm_squared()
    };
    let dist_sq_right = if t_right < 0.0 {
        f64::INFINITY
    } else {
        (vel - (right_cutoff + t_right * right_leg_dir)).norm_squared()
    };

    if dist_sq_cutoff <= dist_sq_left && dist_sq_cutoff <= dist_sq_right {
        let direction = -left.direction;
        return Some(OrcaLine {
            direction,
            point: left_cutoff + radius * inv_th * perp_left(direction),
        });
    }
    if dist_sq_left <= dist_sq_right {
        if left_foreign {
            return None;
        }
        let direction = left_leg_dir;
        return Some(OrcaLine {
            direction,
            point: left_cutoff + radius * inv_th * perp_left(direction),
        });
    }
    if right_foreign {
        return None;
    }
    let direction = -right_leg_dir;
    Some(OrcaLine {
        direction,
        point: right_cutoff + radius * inv_th * perp_left(direction),
    })
}

/// The ORCA half-plane of `agent` induced by `other`: the agent takes half of the smallest
/// change `u` of the relative velocity that leaves the truncated velocity obstacle, and the
/// half-plane's boundary is perpendicular to `u` through `velocity + u / 2`.
fn agent_line(agent: &OrcaAgent, other: &AgentState, time_step_s: f64) -> OrcaLine {
    let inv_th = 1.0 / agent.params.time_horizon_s;
    let rel_pos = other.position - agent.position;
    let rel_vel = agent.velocity - other.velocity;
    let dist_sq = rel_pos.norm_squared();
    let combined_radius = agent.params.radius_m + other.radius_m;
    let combined_radius_sq = combined_radius * combined_radius;

    let (direction, u);
    if dist_sq > combined_radius_sq {
        // No collision. `w` goes from the cut-off circle's centre to the relative velocity.
        let w = rel_vel - inv_th * rel_pos;
        let w_length_sq = w.norm_squared();
        let dot1 = w.dot(&rel_pos);
        if dot1 < 0.0 && dot1 * dot1 > combined_radius_sq * w_length_sq {
            // Project on the cut-off circle.
            let w_length = w_length_sq.sqrt();
            let unit_w = w / w_length;
            direction = perp_right(unit_w);
            u = (combined_radius * inv_th - w_length) * unit_w;
        } else {
            // Project on the left or right leg.
            direction = if det(rel_pos, w) > 0.0 {
                left_leg(rel_pos, combined_radius)
            } else {
                -right_leg(rel_pos, combined_radius)
            };
            u = rel_vel.dot(&direction) * direction - rel_vel;
        }
    } else {
        // Collision: project on the cut-off circle of one time step, to separate within it.
        let inv_dt = 1.0 / time_step_s;
        let w = rel_vel - inv_dt * rel_pos;
        let w_length = w.norm();
        let unit_w = w / w_length;
        direction = perp_right(unit_w);
        u = (combined_radius * inv_dt - w_length) * unit_w;
    }
    OrcaLine {
        direction,
        point: agent.velocity + 0.5 * u,
    }
}

/// Optimises on line `line_no` subject to lines `0..line_no` and the disc of `radius`
/// (RVO2's `linearProgram1`). With `direction_opt`, `opt_velocity` is a unit direction and the
/// extreme point along it is taken; otherwise the point closest to `opt_velocity`. `None` when
/// the constraints leave nothing on this line.
fn linear_program1(
    lines: &[OrcaLine],
    line_no: usize,
    radius: f64,
    opt_velocity: Vector2<f64>,
    direction_opt: bool,
) -> Option<Vector2<f64>> {
    let line = lines[line_no];
    let dot = line.point.dot(&line.direction);
    let discriminant = dot * dot + radius * radius - line.point.norm_squared();
    if discriminant < 0.0 {
        // The max-speed circle fully invalidates this line.
        return None;
    }
    let sqrt_disc = discriminant.sqrt();
    let mut t_left = -dot - sqrt_disc;
    let mut t_right = -dot + sqrt_disc;

    for other in &lines[..line_no] {
        let denominator = det(line.direction, other.direction);
        let numerator = det(other.direction, line.point - other.point);
        if denominator.abs() <= RVO_EPSILON {
            // (Almost) parallel lines: either this line is entirely infeasible or unaffected.
            if numerator < 0.0 {
                return None;
            }
            continue;
        }
        let t = numerator / denominator;
        if denominator >= 0.0 {
            // `other` bounds this line on the right.
            t_right = t_right.min(t);
        } else {
            // `other` bounds this line on the left.
            t_left = t_left.max(t);
        }
        if t_left > t_right {
            return None;
        }
    }

    let t = if direction_opt {
        if opt_velocity.dot(&line.direction) > 0.0 {
            t_right
        } else {
            t_left
        }
    } else {
        let t = line.direction.dot(&(opt_velocity - line.point));
        if t < t_left {
            t_left
        } else if t > t_right {
            t_right
        } else {
            t
        }
    };
    Some(line.point + t * line.direction)
}

/// The 2-D linear program (RVO2's `linearProgram2`): the velocity within the disc of `radius`
/// satisfying all lines that is closest to `opt_velocity` (or extreme along it with
/// `direction_opt`). Returns the result and the index of the first line that could not be
/// satisfied (`lines.len()` on success); on failure the result is the optimum of the lines
/// before it.
fn linear_program2(
    lines: &[OrcaLine],
    radius: f64,
    opt_velocity: Vector2<f64>,
    direction_opt: bool,
) -> (Vector2<f64>, usize) {
    let mut result = if direction_opt {
        // The optimisation velocity is a unit direction here.
        opt_velocity * radius
    } else if opt_velocity.norm_squared() > radius * radius {
        opt_velocity.normalize() * radius
    } else {
        opt_velocity
    };
    for (i, line) in lines.iter().enumerate() {
        if det(line.direction, line.point - result) > 0.0 {
            // The result violates line i: re-optimise on it.
            match linear_program1(lines, i, radius, opt_velocity, direction_opt) {
                Some(r) => result = r,
                None => return (result, i),
            }
        }
    }
    (result, lines.len())
}

/// The 3-D linear program (RVO2's `linearProgram3`), used when the 2-D one is infeasible:
/// keeps the obstacle lines `0..num_obst_lines` hard and minimises the largest distance by
/// which the velocity violates an agent line, starting from line `begin_line`.
fn linear_program3(
    lines: &[OrcaLine],
    num_obst_lines: usize,
    begin_line: usize,
    radius: f64,
    mut result: Vector2<f64>,
) -> Vector2<f64> {
    let mut distance = 0.0;
    for i in begin_line..lines.len() {
        let line_i = lines[i];
        if det(line_i.direction, line_i.point - result) > distance {
            // The result violates line i by more than the current worst: project the earlier
            // agent lines onto line i's bisectors and optimise away from it.
            let mut proj_lines: Vec<OrcaLine> = lines[..num_obst_lines].to_vec();
            for line_j in &lines[num_obst_lines..i] {
                let determinant = det(line_i.direction, line_j.direction);
                let point = if determinant.abs() <= RVO_EPSILON {
                    if line_i.direction.dot(&line_j.direction) > 0.0 {
                        // Parallel, same direction: line j adds nothing.
                        continue;
                    }
                    // Parallel, opposite directions: the bisector is midway.
                    0.5 * (line_i.point + line_j.point)
                } else {
                    line_i.point + (det(line_j.direction, line_i.point - line_j.point) / determinant) * line_i.direction
                };
                proj_lines.push(OrcaLine {
                    point,
                    direction: (line_j.direction - line_i.direction).normalize(),
                });
            }
            let (candidate, fail) = linear_program2(&proj_lines, radius, perp_left(line_i.direction), true);
            // Failure "should in principle not happen" (RVO2): the previous result is feasible
            // by construction, so a failure is floating-point error and the result is kept.
            if fail >= proj_lines.len() {
                result = candidate;
            }
            distance = det(line_i.direction, line_i.point - result);
        }
    }
    result
}

/// Identifies an agent of an [`OrcaSimulator`] (RVO2's agent number).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct AgentId(pub usize);

/// One obstacle vertex in the simulator's linked polygon lists (RVO2's `Obstacle`).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Vertex {
    data: EdgeVertex,
    next: usize,
    prev: usize,
}

/// A node of the obstacle k-d tree (a binary space partition by edge lines).
#[derive(Debug, Clone, Copy)]
struct ObstacleNode {
    /// The vertex starting the splitting edge.
    vertex: usize,
    left: Option<usize>,
    right: Option<usize>,
}

/// RVO2's `RVOSimulator`: agents, polygonal obstacles and a fixed time step.
#[derive(Debug, Clone)]
pub struct OrcaSimulator {
    time_step_s: f64,
    global_time_s: f64,
    defaults: AgentParams,
    agents: Vec<OrcaAgent>,
    vertices: Vec<Vertex>,
    tree: Vec<ObstacleNode>,
    tree_root: Option<usize>,
    /// Per agent, from the last step: ORCA lines and neighbour lists.
    orca_lines: Vec<Vec<OrcaLine>>,
    agent_neighbors: Vec<Vec<AgentId>>,
    obstacle_neighbors: Vec<Vec<usize>>,
}

impl OrcaSimulator {
    /// A simulator with time step `time_step_s` and the parameters new agents get from
    /// [`OrcaSimulator::add_agent_with_defaults`].
    pub fn new(time_step_s: f64, defaults: AgentParams) -> Result<Self, OrcaError> {
        check_time_step(time_step_s)?;
        defaults.validate()?;
        Ok(Self {
            time_step_s,
            global_time_s: 0.0,
            defaults,
            agents: Vec::new(),
            vertices: Vec::new(),
            tree: Vec::new(),
            tree_root: None,
            orca_lines: Vec::new(),
            agent_neighbors: Vec::new(),
            obstacle_neighbors: Vec::new(),
        })
    }

    /// RVO2's `setAgentDefaults`; affects agents added afterwards.
    pub fn set_agent_defaults(&mut self, defaults: AgentParams) -> Result<(), OrcaError> {
        defaults.validate()?;
        self.defaults = defaults;
        Ok(())
    }

    pub fn agent_defaults(&self) -> &AgentParams {
        &self.defaults
    }

    pub fn set_time_step_s(&mut self, time_step_s: f64) -> Result<(), OrcaError> {
        check_time_step(time_step_s)?;
        self.time_step_s = time_step_s;
        Ok(())
    }

    pub fn time_step_s(&self) -> f64 {
        self.time_step_s
    }

    /// Simulated time, seconds: number of steps times the time step (accumulated like RVO2).
    pub fn global_time_s(&self) -> f64 {
        self.global_time_s
    }

    /// Adds an agent at rest at `position` with `params`.
    pub fn add_agent(&mut self, position: Vector2<f64>, params: AgentParams) -> Result<AgentId, OrcaError> {
        check_finite("agent position", position)?;
        params.validate()?;
        self.agents.push(OrcaAgent {
            position,
            velocity: Vector2::zeros(),
            pref_velocity: Vector2::zeros(),
            params,
        });
        self.orca_lines.push(Vec::new());
        self.agent_neighbors.push(Vec::new());
        self.obstacle_neighbors.push(Vec::new());
        Ok(AgentId(self.agents.len() - 1))
    }

    /// Adds an agent at rest at `position` with the current defaults.
    pub fn add_agent_with_defaults(&mut self, position: Vector2<f64>) -> Result<AgentId, OrcaError> {
        self.add_agent(position, self.defaults)
    }

    /// Adds a polygon obstacle (RVO2's `addObstacle`): vertices counter-clockwise around the
    /// obstacle (clockwise for the inside of an enclosing wall); two vertices make a segment.
    /// Returns the index of its first vertex. Takes effect at the next
    /// [`OrcaSimulator::process_obstacles`].
    pub fn add_obstacle(&mut self, vertices: &[Vector2<f64>]) -> Result<usize, OrcaError> {
        let polygon = polygon_vertices(vertices)?;
        let first = self.vertices.len();
        let n = polygon.len();
        for (i, data) in polygon.into_iter().enumerate() {
            self.vertices.push(Vertex {
                data,
                next: first + (i + 1) % n,
                prev: first + (i + n - 1) % n,
            });
        }
        Ok(first)
    }

    /// Builds the obstacle k-d tree (RVO2's `processObstacles`). Edges crossing a splitting
    /// line are split, which adds vertices (see [`OrcaSimulator::num_obstacle_vertices`]).
    pub fn process_obstacles(&mut self) {
        self.tree.clear();
        let all: Vec<usize> = (0..self.vertices.len()).collect();
        self.tree_root = self.build_obstacle_tree(&all);
    }

    /// RVO2's `buildObstacleTreeRecursive`: picks the edge whose line splits the others most
    /// evenly (fewest on the larger side, then on the smaller), splitting straddling edges.
    fn build_obstacle_tree(&mut self, obstacles: &[usize]) -> Option<usize> {
        if obstacles.is_empty() {
            return None;
        }
        let n = obstacles.len();
        let classify = |verts: &[Vertex], i: usize, j: usize| {
            let (i1, i2) = (verts[i].data.point, verts[verts[i].next].data.point);
            let (j1, j2) = (verts[j].data.point, verts[verts[j].next].data.point);
            (left_of(i1, i2, j1), left_of(i1, i2, j2))
        };

        let mut optimal_split = 0;
        let (mut min_left, mut min_right) = (n, n);
        for (i_pos, &i) in obstacles.iter().enumerate() {
            let (mut left_size, mut right_size) = (0usize, 0usize);
            let best = (min_left.max(min_right), min_left.min(min_right));
            for (j_pos, &j) in obstacles.iter().enumerate() {
                if i_pos == j_pos {
                    continue;
                }
                let (j1_left, j2_left) = classify(&self.vertices, i, j);
                if j1_left >= -RVO_EPSILON && j2_left >= -RVO_EPSILON {
                    left_size += 1;
                } else if j1_left <= RVO_EPSILON && j2_left <= RVO_EPSILON {
                    right_size += 1;
                } else {
                    left_size += 1;
                    right_size += 1;
                }
                if (left_size.max(right_size), left_size.min(right_size)) >= best {
                    break;
                }
            }
            if (left_size.max(right_size), left_size.min(right_size)) < best {
                min_left = left_size;
                min_right = right_size;
                optimal_split = i_pos;
            }
        }

        let i = obstacles[optimal_split];
        let mut left_set = Vec::with_capacity(min_left);
        let mut right_set = Vec::with_capacity(min_right);
        for (j_pos, &j) in obstacles.iter().enumerate() {
            if j_pos == optimal_split {
                continue;
            }
            let (j1_left, j2_left) = classify(&self.vertices, i, j);
            if j1_left >= -RVO_EPSILON && j2_left >= -RVO_EPSILON {
                left_set.push(j);
            } else if j1_left <= RVO_EPSILON && j2_left <= RVO_EPSILON {
                right_set.push(j);
            } else {
                // Split edge j at its crossing with edge i's line.
                let i1 = self.vertices[i].data.point;
                let i2 = self.vertices[self.vertices[i].next].data.point;
                let j1 = self.vertices[j].data.point;
                let j2_index = self.vertices[j].next;
                let j2 = self.vertices[j2_index].data.point;
                let t = det(i2 - i1, j1 - i1) / det(i2 - i1, j1 - j2);
                let split_point = j1 + t * (j2 - j1);
                let new_index = self.vertices.len();
                self.vertices.push(Vertex {
                    data: EdgeVertex {
                        point: split_point,
                        direction: self.vertices[j].data.direction,
                        is_convex: true,
                    },
                    next: j2_index,
                    prev: j,
                });
                self.vertices[j].next = new_index;
                self.vertices[j2_index].prev = new_index;
                if j1_left > 0.0 {
                    left_set.push(j);
                    right_set.push(new_index);
                } else {
                    right_set.push(j);
                    left_set.push(new_index);
                }
            }
        }

        let node = self.tree.len();
        self.tree.push(ObstacleNode {
            vertex: i,
            left: None,
            right: None,
        });
        let left = self.build_obstacle_tree(&left_set);
        let right = self.build_obstacle_tree(&right_set);
        self.tree[node].left = left;
        self.tree[node].right = right;
        Some(node)
    }

    /// RVO2's `queryObstacleTreeRecursive`: visits the agent's side first, and the far side
    /// only when the splitting line is within range; edges are offered only when the agent is
    /// on their right (outer) side.
    fn query_obstacle_tree(
        &self,
        node: Option<usize>,
        position: Vector2<f64>,
        range_sq: f64,
        out: &mut Vec<(f64, usize)>,
    ) {
        let Some(node) = node.map(|n| self.tree[n]) else {
            return;
        };
        let v1 = self.vertices[node.vertex];
        let p1 = v1.data.point;
        let p2 = self.vertices[v1.next].data.point;
        let agent_left_of_line = left_of(p1, p2, position);
        let (near, far) = if agent_left_of_line >= 0.0 {
            (node.left, node.right)
        } else {
            (node.right, node.left)
        };
        self.query_obstacle_tree(near, position, range_sq, out);
        let dist_sq_line = agent_left_of_line * agent_left_of_line / (p2 - p1).norm_squared();
        if dist_sq_line < range_sq {
            if agent_left_of_line < 0.0 {
                let dist_sq = dist_sq_point_segment(p1, p2, position);
                if dist_sq < range_sq {
                    insert_sorted(out, dist_sq, node.vertex, None);
                }
            }
            self.query_obstacle_tree(far, position, range_sq, out);
        }
    }

    fn edge(&self, vertex: usize) -> ObstacleEdge {
        let v = self.vertices[vertex];
        ObstacleEdge {
            start: v.data,
            end: self.vertices[v.next].data,
            prev_direction: self.vertices[v.prev].data.direction,
        }
    }

    /// Advances all agents by one time step (RVO2's `doStep`): every agent computes its new
    /// velocity from the same snapshot, then all move.
    pub fn step(&mut self) {
        let mut new_velocities = Vec::with_capacity(self.agents.len());
        let mut agent_sel = Vec::new();
        let mut obst_sel = Vec::new();
        let mut agent_nbrs = Vec::new();
        let mut obst_nbrs = Vec::new();
        for (i, agent) in self.agents.iter().enumerate() {
            obst_sel.clear();
            self.query_obstacle_tree(
                self.tree_root,
                agent.position,
                obstacle_range_sq(&agent.params),
                &mut obst_sel,
            );
            select_agent_neighbors(
                agent.position,
                &agent.params,
                self.agents.iter().map(|a| a.position),
                Some(i),
                &mut agent_sel,
            );
            agent_nbrs.clear();
            agent_nbrs.extend(agent_sel.iter().map(|&(_, j)| self.agents[j].state()));
            obst_nbrs.clear();
            obst_nbrs.extend(obst_sel.iter().map(|&(_, v)| self.edge(v)));

            let mut lines = std::mem::take(&mut self.orca_lines[i]);
            new_velocities.push(orca_velocity(
                agent,
                &agent_nbrs,
                &obst_nbrs,
                self.time_step_s,
                &mut lines,
            ));
            self.orca_lines[i] = lines;
            self.agent_neighbors[i] = agent_sel.iter().map(|&(_, j)| AgentId(j)).collect();
            self.obstacle_neighbors[i] = obst_sel.iter().map(|&(_, v)| v).collect();
        }
        for (agent, v) in self.agents.iter_mut().zip(new_velocities) {
            agent.velocity = v;
            agent.position += v * self.time_step_s;
        }
        self.global_time_s += self.time_step_s;
    }

    pub fn num_agents(&self) -> usize {
        self.agents.len()
    }

    /// All agents, indexed by [`AgentId`]'s number.
    pub fn agents(&self) -> &[OrcaAgent] {
        &self.agents
    }

    pub fn agent(&self, id: AgentId) -> Result<&OrcaAgent, OrcaError> {
        self.agents.get(id.0).ok_or(OrcaError::UnknownAgent {
            id: id.0,
            count: self.agents.len(),
        })
    }

    fn agent_mut(&mut self, id: AgentId) -> Result<&mut OrcaAgent, OrcaError> {
        let count = self.agents.len();
        self.agents
            .get_mut(id.0)
            .ok_or(OrcaError::UnknownAgent { id: id.0, count })
    }

    pub fn agent_position(&self, id: AgentId) -> Result<Vector2<f64>, OrcaError> {
        Ok(self.agent(id)?.position)
    }

    pub fn agent_velocity(&self, id: AgentId) -> Result<Vector2<f64>, OrcaError> {
        Ok(self.agent(id)?.velocity)
    }

    pub fn agent_pref_velocity(&self, id: AgentId) -> Result<Vector2<f64>, OrcaError> {
        Ok(self.agent(id)?.pref_velocity)
    }

    pub fn agent_params(&self, id: AgentId) -> Result<AgentParams, OrcaError> {
        Ok(self.agent(id)?.params)
    }

    /// The agent's ORCA lines from the last step, obstacle lines first.
    pub fn agent_orca_lines(&self, id: AgentId) -> Result<&[OrcaLine], OrcaError> {
        self.agent(id)?;
        Ok(&self.orca_lines[id.0])
    }

    /// The agent's agent neighbours from the last step, closest first.
    pub fn agent_agent_neighbors(&self, id: AgentId) -> Result<&[AgentId], OrcaError> {
        self.agent(id)?;
        Ok(&self.agent_neighbors[id.0])
    }

    /// The agent's obstacle neighbours from the last step (indices of the vertices starting the
    /// edges), closest first.
    pub fn agent_obstacle_neighbors(&self, id: AgentId) -> Result<&[usize], OrcaError> {
        self.agent(id)?;
        Ok(&self.obstacle_neighbors[id.0])
    }

    pub fn set_agent_pref_velocity(&mut self, id: AgentId, pref_velocity: Vector2<f64>) -> Result<(), OrcaError> {
        check_finite("preferred velocity", pref_velocity)?;
        self.agent_mut(id)?.pref_velocity = pref_velocity;
        Ok(())
    }

    pub fn set_agent_position(&mut self, id: AgentId, position: Vector2<f64>) -> Result<(), OrcaError> {
        check_finite("agent position", position)?;
        self.agent_mut(id)?.position = position;
        Ok(())
    }

    pub fn set_agent_velocity(&mut self, id: AgentId, velocity: Vector2<f64>) -> Result<(), OrcaError> {
        check_finite("agent velocity", velocity)?;
        self.agent_mut(id)?.velocity = velocity;
        Ok(())
    }

    pub fn set_agent_params(&mut self, id: AgentId, params: AgentParams) -> Result<(), OrcaError> {
        params.validate()?;
        self.agent_mut(id)?.params = params;
        Ok(())
    }

    /// Number of obstacle vertices, including those added by splitting in
    /// [`OrcaSimulator::process_obstacles`].
    pub fn num_obstacle_vertices(&self) -> usize {
        self.vertices.len()
    }

    pub fn obstacle_vertex(&self, vertex: usize) -> Option<Vector2<f64>> {
        self.vertices.get(vertex).map(|v| v.data.point)
    }

    pub fn next_obstacle_vertex(&self, vertex: usize) -> Option<usize> {
        self.vertices.get(vertex).map(|v| v.next)
    }

    pub fn prev_obstacle_vertex(&self, vertex: usize) -> Option<usize> {
        self.vertices.get(vertex).map(|v| v.prev)
    }

    /// Every obstacle edge (after splitting), e.g. to hand to [`compute_orca_velocity`].
    pub fn obstacle_edges(&self) -> Vec<ObstacleEdge> {
        (0..self.vertices.len()).map(|v| self.edge(v)).collect()
    }
}

fn check_time_step(time_step_s: f64) -> Result<(), OrcaError> {
    if time_step_s.is_finite() && time_step_s > 0.0 {
        Ok(())
    } else {
        Err(OrcaError::InvalidTimeStep { value: time_step_s })
    }
}

fn check_finite(what: &'static str, v: Vector2<f64>) -> Result<(), OrcaError> {
    if v.x.is_finite() && v.y.is_finite() {
        Ok(())
    } else {
        Err(OrcaError::NonFiniteVector { what, x: v.x, y: v.y })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn v(x: f64, y: f64) -> Vector2<f64> {
        Vector2::new(x, y)
    }

    fn params(radius_m: f64, max_speed_mps: f64) -> AgentParams {
        AgentParams::new(10.0, 10, 2.0, 2.0, radius_m, max_speed_mps)
    }

    #[test]
    fn without_constraints_the_preferred_velocity_is_clipped_to_max_speed() {
        let mut agent = OrcaAgent {
            position: v(0.0, 0.0),
            velocity: v(0.0, 0.0),
            pref_velocity: v(3.0, 4.0),
            params: params(0.2, 1.0),
        };
        let out = compute_orca_velocity(&agent, &[], &[], 0.1);
        assert!((out - v(0.6, 0.8)).norm() < 1e-12, "{out:?}");
        agent.pref_velocity = v(0.3, -0.4);
        assert_eq!(compute_orca_velocity(&agent, &[], &[], 0.1), v(0.3, -0.4));
    }

    #[test]
    fn an_agent_that_is_out_of_range_is_ignored() {
        let agent = OrcaAgent {
            position: v(0.0, 0.0),
            velocity: v(1.0, 0.0),
            pref_velocity: v(1.0, 0.0),
            params: params(0.2, 1.0),
        };
        // Straight at us, but 10.5 m away with a 10 m neighbour distance.
        let far = AgentState {
            position: v(10.5, 0.0),
            velocity: v(-1.0, 0.0),
            radius_m: 0.2,
        };
        assert_eq!(compute_orca_velocity(&agent, &[far], &[], 0.1), v(1.0, 0.0));
    }

    /// Runs two agents towards each other's start and returns (closest approach, final
    /// distances from the goals).
    fn head_on(lateral_offset_m: f64) -> (f64, [f64; 2]) {
        let mut sim = OrcaSimulator::new(0.1, params(0.3, 1.0)).unwrap();
        let a = sim.add_agent_with_defaults(v(-3.0, lateral_offset_m)).unwrap();
        let b = sim.add_agent_with_defaults(v(3.0, -lateral_offset_m)).unwrap();
        let goals = [(a, v(3.0, lateral_offset_m)), (b, v(-3.0, -lateral_offset_m))];
        let mut min_dist = f64::INFINITY;
        for _ in 0..150 {
            for &(id, goal) in &goals {
                let to_goal = goal - sim.agent_position(id).unwrap();
                let pref = if to_goal.norm() > 1.0 {
                    to_goal.normalize()
                } else {
                    to_goal
                };
                sim.set_agent_pref_velocity(id, pref).unwrap();
            }
            sim.step();
            min_dist = min_dist.min((sim.agent_position(a).unwrap() - sim.agent_position(b).unwrap()).norm());
        }
        let err = goals.map(|(id, goal)| (sim.agent_position(id).unwrap() - goal).norm());
        (min_dist, err)
    }

    #[test]
    fn two_agents_head_on_pass_without_collision() {
        // 5 cm off the common line each (RVO2 0.4.3: closest approach 0.6035 m, both within
        // 3e-5 m of their goals after 15 s).
        let (min_dist, err) = head_on(0.05);
        assert!(
            min_dist >= 0.6 - 1e-9,
            "closest approach {min_dist} m < combined radius 0.6 m"
        );
        assert!(min_dist < 0.65, "they should pass close, not detour: {min_dist} m");
        assert!(err.iter().all(|&e| e < 1e-3), "distances from goals {err:?}");
    }

    #[test]
    fn exactly_head_on_agents_stop_short_of_each_other_like_rvo2() {
        // A perfectly symmetric encounter has no side to pass on: RVO2 brings both agents to a
        // halt just outside contact (0.3013 m from the centre after 15 s), and so does the
        // port. Safe, though a policy must break such ties itself.
        let (min_dist, err) = head_on(0.0);
        assert!(min_dist >= 0.6 - 1e-9, "closest approach {min_dist} m");
        assert!(min_dist < 0.61, "{min_dist}");
        assert!(err.iter().all(|&e| e > 3.0), "{err:?}");
    }

    #[test]
    fn an_agent_stops_at_a_wall() {
        let p = params(0.25, 1.0);
        let mut sim = OrcaSimulator::new(0.1, p).unwrap();
        let id = sim.add_agent_with_defaults(v(0.0, 0.0)).unwrap();
        // A wall 2 m ahead, 4 m wide and 0.2 m thick, counter-clockwise.
        sim.add_obstacle(&[v(2.0, -2.0), v(2.2, -2.0), v(2.2, 2.0), v(2.0, 2.0)])
            .unwrap();
        sim.process_obstacles();
        // The approach is asymptotic (the obstacle half-plane allows gap / time_horizon_obst);
        // RVO2 0.4.3 is at x = 1.7396 m, 0.0055 m/s after 100 steps.
        for _ in 0..300 {
            // Keeps wanting to drive straight through the wall.
            sim.set_agent_pref_velocity(id, v(1.0, 0.0)).unwrap();
            sim.step();
            let x = sim.agent_position(id).unwrap().x;
            assert!(x + 0.25 <= 2.0 + 1e-9, "agent at x = {x} m penetrates the wall at 2 m");
        }
        let pos = sim.agent_position(id).unwrap();
        assert!(pos.x > 1.749, "agent should have closed in on the wall, is at {pos:?}");
        assert!(
            sim.agent_velocity(id).unwrap().norm() < 1e-3,
            "agent should have stopped"
        );
        assert!(!sim.agent_obstacle_neighbors(id).unwrap().is_empty());
    }

    #[test]
    fn max_neighbors_keeps_the_closest_agents_sorted() {
        let mut sim = OrcaSimulator::new(0.1, AgentParams::new(5.0, 2, 2.0, 2.0, 0.1, 1.0)).unwrap();
        let me = sim.add_agent_with_defaults(v(0.0, 0.0)).unwrap();
        for &x in &[3.0, 1.0, 4.0, 2.0, 6.0] {
            sim.add_agent_with_defaults(v(x, 0.0)).unwrap();
        }
        sim.step();
        // Ids 2 (at 1 m) and 4 (at 2 m); 3 m, 4 m drop out, 6 m is out of range.
        assert_eq!(sim.agent_agent_neighbors(me).unwrap(), &[AgentId(2), AgentId(4)]);
    }

    #[test]
    fn obstacle_tree_splits_an_edge_that_straddles_a_splitting_line() {
        let mut sim = OrcaSimulator::new(0.1, AgentParams::default()).unwrap();
        // Three segments: the middle one's line (y = 0) cuts the crossing segment at (0, 0);
        // whichever is the best splitter, one edge straddles another's line.
        sim.add_obstacle(&[v(-1.0, 0.0), v(1.0, 0.0)]).unwrap();
        sim.add_obstacle(&[v(0.0, -1.0), v(0.0, 1.0)]).unwrap();
        sim.add_obstacle(&[v(3.0, 0.5), v(4.0, 0.5)]).unwrap();
        sim.process_obstacles();
        assert!(sim.num_obstacle_vertices() > 6, "no split happened");
        // The linked lists stay consistent and split points lie on the original segments.
        for i in 0..sim.num_obstacle_vertices() {
            let next = sim.next_obstacle_vertex(i).unwrap();
            assert_eq!(sim.prev_obstacle_vertex(next), Some(i));
        }
        for i in 6..sim.num_obstacle_vertices() {
            let p = sim.obstacle_vertex(i).unwrap();
            assert!(
                p.x.abs() < 1e-12 || p.y.abs() < 1e-12 || (p.y - 0.5).abs() < 1e-12,
                "split point {p:?}"
            );
        }
    }

    #[test]
    fn pure_function_equals_the_simulator_step() {
        let p = params(0.3, 1.2);
        let mut sim = OrcaSimulator::new(0.25, p).unwrap();
        let square = [v(1.0, 1.0), v(2.0, 1.0), v(2.0, 2.0), v(1.0, 2.0)];
        sim.add_obstacle(&square).unwrap();
        sim.process_obstacles();
        let starts = [v(0.0, 0.0), v(3.0, 0.2), v(0.5, 3.0), v(2.5, 2.8)];
        for (i, &s) in starts.iter().enumerate() {
            let id = sim.add_agent_with_defaults(s).unwrap();
            sim.set_agent_velocity(id, v(0.3 * i as f64, -0.2)).unwrap();
            sim.set_agent_pref_velocity(id, (v(1.5, 1.5) - s).normalize()).unwrap();
        }
        let before: Vec<OrcaAgent> = sim.agents().to_vec();
        let edges = obstacle_edges_from_polygon(&square).unwrap();
        assert_eq!(sim.num_obstacle_vertices(), 4, "one convex polygon is never split");
        sim.step();
        for (i, agent) in before.iter().enumerate() {
            let others: Vec<AgentState> = before
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(_, a)| a.state())
                .collect();
            let expected = compute_orca_velocity(agent, &others, &edges, 0.25);
            assert_eq!(sim.agent_velocity(AgentId(i)).unwrap(), expected, "agent {i}");
        }
    }

    #[test]
    fn polygons_are_validated() {
        assert!(matches!(
            obstacle_edges_from_polygon(&[v(0.0, 0.0)]),
            Err(OrcaError::TooFewVertices { count: 1 })
        ));
        assert!(matches!(
            obstacle_edges_from_polygon(&[v(0.0, 0.0), v(f64::NAN, 1.0)]),
            Err(OrcaError::NonFiniteVertex { index: 1, .. })
        ));
        assert!(matches!(
            obstacle_edges_from_polygon(&[v(0.0, 0.0), v(1.0, 0.0), v(1.0, 0.0)]),
            Err(OrcaError::ZeroLengthEdge { index: 1, next: 2, .. })
        ));
        // Convexity: the reflex corner of an L is the only non-convex vertex.
        let l_shape = [
            v(0.0, 0.0),
            v(2.0, 0.0),
            v(2.0, 1.0),
            v(1.0, 1.0),
            v(1.0, 2.0),
            v(0.0, 2.0),
        ];
        let convex: Vec<bool> = obstacle_edges_from_polygon(&l_shape)
            .unwrap()
            .iter()
            .map(|e| e.start.is_convex)
            .collect();
        assert_eq!(convex, [true, true, true, false, true, true]);
    }

    #[test]
    fn bad_ids_and_values_are_errors_not_panics() {
        let mut sim = OrcaSimulator::new(0.1, AgentParams::default()).unwrap();
        assert!(matches!(
            sim.agent_position(AgentId(0)),
            Err(OrcaError::UnknownAgent { id: 0, count: 0 })
        ));
        let id = sim.add_agent_with_defaults(v(0.0, 0.0)).unwrap();
        assert!(sim.set_agent_velocity(id, v(f64::INFINITY, 0.0)).is_err());
        assert!(sim.set_time_step_s(0.0).is_err());
        assert!(OrcaSimulator::new(f64::NAN, AgentParams::default()).is_err());
        let bad = AgentParams {
            time_horizon_s: -1.0,
            ..AgentParams::default()
        };
        assert!(sim.add_agent(v(0.0, 0.0), bad).is_err());
    }

    #[test]
    fn params_validate_and_reject_unknown_keys() {
        AgentParams::default().validate().unwrap();
        assert!(AgentParams {
            max_speed_mps: f64::NAN,
            ..AgentParams::default()
        }
        .validate()
        .is_err());
        let parsed: AgentParams = toml::from_str("radius_m = 0.3").unwrap();
        assert_eq!(
            parsed,
            AgentParams {
                radius_m: 0.3,
                ..AgentParams::default()
            }
        );
        assert!(toml::from_str::<AgentParams>("radius = 0.3").is_err());
    }

    fn arb_vec(range: f64) -> impl Strategy<Value = Vector2<f64>> {
        (-range..range, -range..range).prop_map(|(x, y)| Vector2::new(x, y))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        /// Whatever the constraints (feasible or not, colliding or not), the chosen velocity
        /// lies in the max-speed disc.
        #[test]
        fn never_faster_than_max_speed(
            pref in arb_vec(3.0),
            vel in arb_vec(1.5),
            max_speed in 0.05f64..2.0,
            others in proptest::collection::vec((arb_vec(2.0), arb_vec(1.5), 0.05f64..0.5), 0..8),
            box_min in arb_vec(2.0),
            box_size in (0.1f64..1.0, 0.1f64..1.0),
        ) {
            let agent = OrcaAgent {
                position: v(0.0, 0.0),
                velocity: vel,
                pref_velocity: pref,
                params: AgentParams::new(5.0, 10, 2.0, 1.0, 0.2, max_speed),
            };
            let neighbours: Vec<AgentState> = others
                .iter()
                .map(|&(position, velocity, radius_m)| AgentState { position, velocity, radius_m })
                .collect();
            let (w, h) = box_size;
            let edges = obstacle_edges_from_polygon(&[
                box_min,
                box_min + v(w, 0.0),
                box_min + v(w, h),
                box_min + v(0.0, h),
            ])
            .unwrap();
            let out = compute_orca_velocity(&agent, &neighbours, &edges, 0.1);
            prop_assert!(out.x.is_finite() && out.y.is_finite());
            // Linear program 3 works to RVO2's epsilon (1e-5), so the speed limit holds to that
            // too (seen: 1.8e-8 relative over, from the same arithmetic as RVO2's).
            prop_assert!(out.norm() <= max_speed + RVO_EPSILON, "|{:?}| > {}", out, max_speed);
        }
    }
}
