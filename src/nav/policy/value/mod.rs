//! CrowdNav's value-network robot policies (Chen et al. 2019, "Crowd-Robot Interaction"):
//! CADRL and SARL, as the paper's baselines for MORP.
//!
//! A value network `V(joint state)` scores the state after each of 81 candidate actions
//! (one-step lookahead): `value(a) = R(s, a) + gamma^(dt * v_pref) * V(s')`, where `s'`
//! propagates the robot by the action and every human by its current velocity, and `R` is
//! CrowdNav's reward (+1 at the goal, -0.25 on collision, a discomfort penalty within 0.2 m).
//! The action with the largest value is taken.
//!
//! Entry points: [`SelfState`] and [`HumanState`] (world frame, CrowdNav's `FullState` and
//! `ObservableState`), [`rotate`] (CrowdNav's agent-centred 13-d joint state), [`ActionSpace`],
//! [`ValuePolicy::choose`]. The networks are in [`net`].
//!
//! Departures from CrowdNav, on purpose:
//! - The lookahead always propagates humans at constant velocity (CrowdNav's `query_env =
//!   false` path). CrowdNav's default asks the simulator for the humans' true next step,
//!   which a robot cannot do; ours must run on a camera.
//! - With no human in view the value of the crowd is undefined (CrowdNav always has five);
//!   the policy then goes straight to the goal at the preferred speed.
//! - [`ValuePolicy::choose_scaled`] lets a robot slower than the network's training speed use
//!   it: all velocities are divided by the robot's preferred speed (a change of time unit,
//!   which leaves positions, radii and the geometry of every encounter as they are).

pub mod net;

use crate::nav::geom::{wrap_angle, Vector2};

/// The robot's full state in the world frame (CrowdNav's `FullState`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelfState {
    pub px: f64,
    pub py: f64,
    pub vx: f64,
    pub vy: f64,
    pub radius_m: f64,
    pub gx: f64,
    pub gy: f64,
    pub v_pref_mps: f64,
    /// Heading, radians (used only by unicycle kinematics).
    pub theta_rad: f64,
}

/// A human (or any moving disc) as the robot observes it, world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HumanState {
    pub px: f64,
    pub py: f64,
    pub vx: f64,
    pub vy: f64,
    pub radius_m: f64,
}

/// Length of the robot part of the joint state (`dg, v_pref, theta, radius, vx, vy`).
pub const SELF_DIM: usize = 6;
/// Length of one rotated joint state (robot 6 + human 7).
pub const JOINT_DIM: usize = 13;

/// CrowdNav's `rotate`: the joint state of the robot and one human in the frame whose x axis
/// points from the robot to its goal, as `[dg, v_pref, theta, radius, vx, vy, px1, py1, vx1,
/// vy1, radius1, da, radius_sum]`. `theta` is the heading relative to that axis for a unicycle
/// and 0 for a holonomic robot.
pub fn rotate(s: &SelfState, h: &HumanState, holonomic: bool) -> [f32; JOINT_DIM] {
    let (dx, dy) = (s.gx - s.px, s.gy - s.py);
    let rot = dy.atan2(dx);
    let (sin, cos) = rot.sin_cos();
    let dg = dx.hypot(dy);
    let vx = s.vx * cos + s.vy * sin;
    let vy = s.vy * cos - s.vx * sin;
    let theta = if holonomic { 0.0 } else { wrap_angle(s.theta_rad - rot) };
    let vx1 = h.vx * cos + h.vy * sin;
    let vy1 = h.vy * cos - h.vx * sin;
    let (rx, ry) = (h.px - s.px, h.py - s.py);
    let px1 = rx * cos + ry * sin;
    let py1 = ry * cos - rx * sin;
    let da = rx.hypot(ry);
    [
        dg,
        s.v_pref_mps,
        theta,
        s.radius_m,
        vx,
        vy,
        px1,
        py1,
        vx1,
        vy1,
        h.radius_m,
        da,
        s.radius_m + h.radius_m,
    ]
    .map(|v| v as f32)
}

/// One robot action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// A holonomic velocity, world frame, m/s.
    Xy { vx: f64, vy: f64 },
    /// A unicycle action: speed along the new heading, m/s, and the heading change this step.
    Rot { v: f64, rotation_rad: f64 },
}

impl Action {
    pub const STOP_XY: Action = Action::Xy { vx: 0.0, vy: 0.0 };
}

/// CrowdNav's discrete action space: stop, plus 5 speeds on an exponential scale
/// (`(e^((i+1)/5) - 1) / (e - 1) * v_pref`) times 16 headings (holonomic: all around; unicycle:
/// rotations in [-pi/4, pi/4]).
#[derive(Debug, Clone, PartialEq)]
pub struct ActionSpace {
    pub holonomic: bool,
    pub actions: Vec<Action>,
}

/// Speed samples of the action space.
pub const SPEED_SAMPLES: usize = 5;
/// Heading samples of the action space.
pub const ROTATION_SAMPLES: usize = 16;

impl ActionSpace {
    pub fn crowdnav(v_pref_mps: f64, holonomic: bool) -> Self {
        let e = std::f64::consts::E;
        let speeds: Vec<f64> = (0..SPEED_SAMPLES)
            .map(|i| ((((i + 1) as f64) / SPEED_SAMPLES as f64).exp() - 1.0) / (e - 1.0) * v_pref_mps)
            .collect();
        let rotations: Vec<f64> = if holonomic {
            (0..ROTATION_SAMPLES)
                .map(|k| 2.0 * std::f64::consts::PI * k as f64 / ROTATION_SAMPLES as f64)
                .collect()
        } else {
            let q = std::f64::consts::FRAC_PI_4;
            (0..ROTATION_SAMPLES)
                .map(|k| -q + 2.0 * q * k as f64 / (ROTATION_SAMPLES - 1) as f64)
                .collect()
        };
        let mut actions = vec![if holonomic {
            Action::STOP_XY
        } else {
            Action::Rot {
                v: 0.0,
                rotation_rad: 0.0,
            }
        }];
        for &r in &rotations {
            for &s in &speeds {
                actions.push(if holonomic {
                    Action::Xy {
                        vx: s * r.cos(),
                        vy: s * r.sin(),
                    }
                } else {
                    Action::Rot { v: s, rotation_rad: r }
                });
            }
        }
        Self { holonomic, actions }
    }

    pub fn len(&self) -> usize {
        self.actions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}

/// The robot after `action` for `dt_s` (CrowdNav's `propagate`).
pub fn propagate_self(s: &SelfState, action: Action, dt_s: f64) -> SelfState {
    let mut n = *s;
    match action {
        Action::Xy { vx, vy } => {
            n.vx = vx;
            n.vy = vy;
        }
        Action::Rot { v, rotation_rad } => {
            n.theta_rad = wrap_angle(s.theta_rad + rotation_rad);
            n.vx = v * n.theta_rad.cos();
            n.vy = v * n.theta_rad.sin();
        }
    }
    n.px += n.vx * dt_s;
    n.py += n.vy * dt_s;
    n
}

/// A human after `dt_s` at its current velocity.
pub fn propagate_human(h: &HumanState, dt_s: f64) -> HumanState {
    HumanState {
        px: h.px + h.vx * dt_s,
        py: h.py + h.vy * dt_s,
        ..*h
    }
}

/// CrowdNav's reward constants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardParams {
    pub success: f64,
    pub collision: f64,
    pub discomfort_dist_m: f64,
    pub discomfort_penalty_factor: f64,
}

impl Default for RewardParams {
    fn default() -> Self {
        Self {
            success: 1.0,
            collision: -0.25,
            discomfort_dist_m: 0.2,
            discomfort_penalty_factor: 0.5,
        }
    }
}

/// CrowdNav's lookahead reward for the robot at `s` among `humans` (positions only).
pub fn lookahead_reward(s: &SelfState, humans: &[HumanState], r: &RewardParams, dt_s: f64) -> f64 {
    let mut dmin = f64::INFINITY;
    for h in humans {
        let d = (s.px - h.px).hypot(s.py - h.py) - s.radius_m - h.radius_m;
        if d < 0.0 {
            return r.collision;
        }
        dmin = dmin.min(d);
    }
    if (s.px - s.gx).hypot(s.py - s.gy) < s.radius_m {
        r.success
    } else if dmin < r.discomfort_dist_m {
        (dmin - r.discomfort_dist_m) * r.discomfort_penalty_factor * dt_s
    } else {
        0.0
    }
}

/// Fills `out` with the rotated joint states `[actions x humans x 13]` after each action
/// (the network's lookahead batch), returning each action's reward.
pub fn lookahead_batch(
    s: &SelfState,
    humans: &[HumanState],
    space: &ActionSpace,
    dt_s: f64,
    reward: &RewardParams,
    out: &mut Vec<f32>,
) -> Vec<f64> {
    out.clear();
    out.reserve(space.len() * humans.len() * JOINT_DIM);
    let next_humans: Vec<HumanState> = humans.iter().map(|h| propagate_human(h, dt_s)).collect();
    space
        .actions
        .iter()
        .map(|&a| {
            let n = propagate_self(s, a, dt_s);
            for h in &next_humans {
                out.extend_from_slice(&rotate(&n, h, space.holonomic));
            }
            lookahead_reward(&n, &next_humans, reward, dt_s)
        })
        .collect()
}

/// A value network's policy: the discrete action space, the discount and the step.
#[derive(Debug, Clone)]
pub struct ValuePolicy {
    pub net: net::ValueNet,
    pub space: ActionSpace,
    pub gamma: f64,
    pub dt_s: f64,
    pub reward: RewardParams,
}

/// What [`ValuePolicy::choose`] picked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Choice {
    pub index: usize,
    pub action: Action,
    /// Its lookahead value (NaN when no human was in view).
    pub value: f64,
}

impl ValuePolicy {
    /// CrowdNav's settings (gamma 0.9, 0.25 s steps) around `net`, for a robot of preferred
    /// speed `v_pref_mps`.
    pub fn new(net: net::ValueNet, v_pref_mps: f64) -> Self {
        let holonomic = net.meta().holonomic;
        Self {
            net,
            space: ActionSpace::crowdnav(v_pref_mps, holonomic),
            gamma: 0.9,
            dt_s: 0.25,
            reward: RewardParams::default(),
        }
    }

    /// The action with the best lookahead value; with no human, the action closest to the
    /// preferred velocity straight to the goal. `scratch` holds the batch between calls.
    pub fn choose(
        &self,
        s: &SelfState,
        humans: &[HumanState],
        scratch: &mut Vec<f32>,
    ) -> Result<Choice, net::NetError> {
        if humans.is_empty() {
            return Ok(self.toward_goal(s));
        }
        let rewards = lookahead_batch(s, humans, &self.space, self.dt_s, &self.reward, scratch);
        let values = self.net.values(scratch, self.space.len(), humans.len())?;
        let discount = self.gamma.powf(self.dt_s * s.v_pref_mps);
        let mut best = Choice {
            index: 0,
            action: self.space.actions[0],
            value: f64::NEG_INFINITY,
        };
        for (i, (r, v)) in rewards.iter().zip(&values).enumerate() {
            let q = r + discount * *v as f64;
            if q > best.value {
                best = Choice {
                    index: i,
                    action: self.space.actions[i],
                    value: q,
                };
            }
        }
        Ok(best)
    }

    /// [`ValuePolicy::choose`] for a robot whose speed differs from the action space's: every
    /// velocity is divided by `speed_scale` (the robot's preferred speed over the network's),
    /// and the chosen action's velocity is multiplied back. A change of time unit: distances
    /// and who-meets-whom-where stay the same.
    pub fn choose_scaled(
        &self,
        s: &SelfState,
        humans: &[HumanState],
        speed_scale: f64,
        scratch: &mut Vec<f32>,
    ) -> Result<Choice, net::NetError> {
        let k = if speed_scale > 0.0 && speed_scale.is_finite() {
            1.0 / speed_scale
        } else {
            1.0
        };
        let s_scaled = SelfState {
            vx: s.vx * k,
            vy: s.vy * k,
            v_pref_mps: s.v_pref_mps * k,
            ..*s
        };
        let h_scaled: Vec<HumanState> = humans
            .iter()
            .map(|h| HumanState {
                vx: h.vx * k,
                vy: h.vy * k,
                ..*h
            })
            .collect();
        let mut c = self.choose(&s_scaled, &h_scaled, scratch)?;
        c.action = match c.action {
            Action::Xy { vx, vy } => Action::Xy { vx: vx / k, vy: vy / k },
            Action::Rot { v, rotation_rad } => Action::Rot { v: v / k, rotation_rad },
        };
        Ok(c)
    }

    fn toward_goal(&self, s: &SelfState) -> Choice {
        let to_goal = Vector2::new(s.gx - s.px, s.gy - s.py);
        let want = if to_goal.norm() > 1e-9 {
            to_goal.normalize() * s.v_pref_mps.min(to_goal.norm() / self.dt_s)
        } else {
            Vector2::zeros()
        };
        let velocity_of = |a: &Action| action_velocity(*a, s.theta_rad);
        let (index, action) = self
            .space
            .actions
            .iter()
            .enumerate()
            .min_by(|a, b| {
                (velocity_of(a.1) - want)
                    .norm()
                    .total_cmp(&(velocity_of(b.1) - want).norm())
            })
            .map(|(i, a)| (i, *a))
            .unwrap_or((0, Action::STOP_XY));
        Choice {
            index,
            action,
            value: f64::NAN,
        }
    }
}

/// The holonomic velocity of an action taken from heading `theta_rad` (world frame).
pub fn action_velocity(action: Action, theta_rad: f64) -> Vector2<f64> {
    match action {
        Action::Xy { vx, vy } => Vector2::new(vx, vy),
        Action::Rot { v, rotation_rad } => {
            let t = theta_rad + rotation_rad;
            Vector2::new(t.cos(), t.sin()) * v
        }
    }
}

#[cfg(test)]
mod tests;
