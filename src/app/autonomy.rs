//! The control stack: who commands the wheels, decided once per depth frame.
//!
//! [`Autonomy`] runs MORP on every frame and arbitrates between the e-stop, teleop, the global
//! path follower and the local policy (MORP-RB or MORP-IL), in that order of precedence. It is
//! plain synchronous code: the headless runner and the benchmark call it in lockstep with the
//! simulator, the console's control task calls it in real time. Operator intents arrive as
//! [`Command`]s through [`Autonomy::handle`].
//!
//! As in the original integration, the path follower drives while the way ahead is clear and the
//! local policy takes over when MORP reports an obstacle closer than the follower's
//! `handover_distance_m` (released again beyond `release_distance_m`) in the
//! lanes the robot is about to drive through, steering towards the follower's pursuit point. The
//! path comes from the caller ([`Autonomy::set_path`]) or, when the stack has a map
//! ([`Autonomy::set_planning_map`]), from the global planner, which plans each goal and plans
//! again when the follower strays or finds the path blocked. Without a path (no map, or no
//! route), the local policy drives straight at the goal, which is the paper's Gazebo experiment.
//!
//! Planning runs inline (the headless runner and the benchmark: deterministic, in simulated
//! time) or, in the console, on a planner thread of its own
//! ([`Autonomy::set_planning_map_background`]), so one A* (67 ms corner to corner on the Willow Garage
//! map) never stalls the control loop. While a plan is on its way the local policy heads for the
//! goal, as it does without a map; a plan for an old goal or an old request is dropped when it
//! arrives. A planner thread that dies is a fault: the robot stops and says so.

use std::sync::mpsc::{self, Receiver, SyncSender, TryRecvError};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::app::episode::{Controller, RobotState};
use crate::app::telemetry::{Blocker, Command, Commander, LaneStop, LaneView, LocalPolicyKind};
use crate::config::{check_range, Config, ConfigError};
use crate::hw::{DepthFrame, VelocityCommand};
use crate::nav::astar::Workspace;
use crate::nav::depth::{CameraMount, Intrinsics};
use crate::nav::follower::{follow, FollowerInput, FollowerState, FollowerStatus, MorpReport};
use crate::nav::geom::{Point2, Pose2};
use crate::nav::morp::{LaneStop as MorpStop, MorpError, MorpOutput, MorpParams, MorpScanner};
use crate::nav::planner::{PlanError, PlanningMap};
use crate::nav::policy::rb::MorpRb;
use crate::nav::policy::{limit_command, LocalPolicy, PolicyInput};

/// Arbitration settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutonomyConfig {
    /// The goal counts as reached within this distance, meters.
    pub goal_tolerance_m: f64,
    /// Teleop forward motion is refused when the central lanes end closer than this, meters.
    pub teleop_guard_m: f64,
}

impl Default for AutonomyConfig {
    fn default() -> Self {
        Self {
            goal_tolerance_m: 0.3,
            teleop_guard_m: 0.25,
        }
    }
}

impl AutonomyConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("autonomy.goal_tolerance_m", self.goal_tolerance_m, 0.05, 5.0)?;
        check_range("autonomy.teleop_guard_m", self.teleop_guard_m, 0.0, 2.0)?;
        Ok(())
    }
}

/// What one decision produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    pub cmd: VelocityCommand,
    pub commander: Commander,
    pub blocker: Blocker,
    pub lanes: Vec<LaneView>,
}

/// The control stack's state.
pub struct Autonomy {
    cfg: Config,
    morp_params: MorpParams,
    scanner: Option<(
        MorpScanner,
        crate::nav::depth::Intrinsics,
        crate::nav::depth::CameraMount,
    )>,
    morp: MorpOutput,
    rb: MorpRb,
    il: Option<Box<dyn LocalPolicy + Send>>,
    local: LocalPolicyKind,
    goal: Option<Pose2>,
    path: Vec<Point2<f64>>,
    follower: FollowerState,
    replan_requested: bool,
    /// The planning map was replaced by a newer one: plan again, keeping the path meanwhile.
    map_refreshed: bool,
    /// The global planner, when the robot has a map (see [`Autonomy::set_planning_map`]).
    planner: Option<Planner>,
    /// Why planning to the current goal last failed; cleared by a new goal or map.
    plan_failure: Option<PlanError>,
    estop: bool,
    teleop: Option<(f64, VelocityCommand)>,
    last_cmd: VelocityCommand,
    last_decision_s: Option<f64>,
    fault: Option<String>,
    /// Whether the pose given to `decide_frame` can be driven on (localization tracking).
    localized: bool,
}

/// Where plans come from.
enum Planner {
    /// Planned on the calling thread, within the frame that needs the plan.
    Inline(Box<PlanningMap>, Workspace),
    /// Planned on a thread of its own; requests and results carry a sequence number.
    Background {
        map: Arc<PlanningMap>,
        requests: SyncSender<PlanRequest>,
        results: Receiver<PlanResult>,
        /// The request whose answer is still awaited.
        pending: Option<u64>,
        next_id: u64,
        /// Set when the thread is gone: a fault that stops the robot.
        dead: Option<String>,
    },
}

impl Planner {
    fn map(&self) -> &PlanningMap {
        match self {
            Planner::Inline(m, _) => m,
            Planner::Background { map, .. } => map,
        }
    }
}

struct PlanRequest {
    id: u64,
    /// The map to plan on: the newest one when the request was made (SLAM's map grows).
    map: Arc<PlanningMap>,
    start: Point2<f64>,
    goal: Point2<f64>,
}

struct PlanResult {
    id: u64,
    plan: Result<Vec<Point2<f64>>, PlanError>,
}

/// The planner thread: answers the newest request, dropping older ones still queued, until the
/// request channel closes (the map was replaced or the stack dropped).
fn planner_thread(requests: Receiver<PlanRequest>, results: SyncSender<PlanResult>) {
    let mut ws = Workspace::new();
    while let Ok(mut req) = requests.recv() {
        while let Ok(newer) = requests.try_recv() {
            req = newer;
        }
        let plan = req.map.plan(req.start, req.goal, &mut ws, None).map(|p| p.waypoints);
        if results.send(PlanResult { id: req.id, plan }).is_err() {
            return;
        }
    }
}

impl Autonomy {
    pub fn new(cfg: &Config) -> Result<Self, ConfigError> {
        Ok(Self {
            morp_params: cfg.morp.clone(),
            scanner: None,
            morp: MorpOutput::default(),
            rb: MorpRb::new(cfg.rb.clone(), cfg.robot.clone())?,
            il: None,
            local: LocalPolicyKind::Rb,
            goal: None,
            path: Vec::new(),
            follower: FollowerState::new(),
            replan_requested: false,
            map_refreshed: false,
            localized: true,
            planner: None,
            plan_failure: None,
            estop: false,
            teleop: None,
            last_cmd: VelocityCommand::STOP,
            last_decision_s: None,
            fault: None,
            cfg: cfg.clone(),
        })
    }

    pub fn goal(&self) -> Option<Pose2> {
        self.goal
    }
    pub fn estop(&self) -> bool {
        self.estop
    }
    pub fn local_policy(&self) -> LocalPolicyKind {
        self.local
    }
    pub fn max_step_mm(&self) -> f64 {
        self.morp_params.max_step_mm
    }
    pub fn morp_output(&self) -> &MorpOutput {
        &self.morp
    }

    /// Installs the MORP-IL policy (switching to it is refused until one is installed).
    pub fn set_il_policy(&mut self, policy: Box<dyn LocalPolicy + Send>) {
        self.il = Some(policy);
    }

    /// The global path to follow, in the goal's frame (empty: none).
    pub fn set_path(&mut self, path: Vec<Point2<f64>>) {
        self.path = path;
        self.follower.reset();
        self.replan_requested = false;
    }

    pub fn path(&self) -> &[Point2<f64>] {
        &self.path
    }

    /// Gives the stack a map to plan on (in the goal's frame), or takes it away. With a map,
    /// every goal is planned from the current pose with the global planner before the follower
    /// drives, and planned again whenever the follower strays from the path or finds it
    /// blocked; the replan requests are then handled here rather than by the caller.
    pub fn set_planning_map(&mut self, map: Option<PlanningMap>) {
        self.planner = map.map(|m| Planner::Inline(Box::new(m), Workspace::new()));
        self.path.clear();
        self.plan_failure = None;
    }

    /// Like [`Self::set_planning_map`], but plans on a thread of its own, so the caller's loop
    /// never waits for A*. The thread ends when the map is replaced or the stack is dropped.
    pub fn set_planning_map_background(&mut self, map: impl Into<Arc<PlanningMap>>) -> std::io::Result<()> {
        let map = map.into();
        let (req_tx, req_rx) = mpsc::sync_channel(4);
        let (res_tx, res_rx) = mpsc::sync_channel(4);
        std::thread::Builder::new()
            .name("planner".into())
            .spawn(move || planner_thread(req_rx, res_tx))?;
        self.planner = Some(Planner::Background {
            map,
            requests: req_tx,
            results: res_rx,
            pending: None,
            next_id: 0,
            dead: None,
        });
        self.path.clear();
        self.plan_failure = None;
        Ok(())
    }

    /// A newer map of the same place (SLAM's growing map). Later plans use it; a goal being
    /// driven to is planned again on it at the next frame, and the current path is followed
    /// until the new one arrives (unlike a new goal or a stray, the old path is still good).
    /// Without a planner yet, it starts one in the background.
    pub fn refresh_planning_map(&mut self, map: Arc<PlanningMap>) -> std::io::Result<()> {
        match &mut self.planner {
            None => return self.set_planning_map_background(map),
            Some(Planner::Background { map: current, .. }) => *current = map,
            Some(Planner::Inline(current, _)) => **current = Arc::unwrap_or_clone(map),
        }
        // A goal that could not be reached may be reachable in the bigger map.
        self.plan_failure = None;
        self.map_refreshed = self.goal.is_some();
        Ok(())
    }

    /// Whether a background plan has been asked for and not yet received.
    pub fn planning(&self) -> bool {
        matches!(self.planner, Some(Planner::Background { pending: Some(_), .. }))
    }

    fn take_plan(&mut self, plan: Result<Vec<Point2<f64>>, PlanError>) {
        match plan {
            Ok(waypoints) => {
                self.path = waypoints;
                self.follower.reset();
                self.plan_failure = None;
            }
            Err(e) => {
                self.path.clear();
                self.plan_failure = Some(e);
            }
        }
    }

    /// Why the last plan to the current goal failed, if it did (the local policy then drives
    /// straight at the goal).
    pub fn plan_failure(&self) -> Option<&PlanError> {
        self.plan_failure.as_ref()
    }

    /// Plans from `pose` to the goal when there is a map and either no path yet or a replan
    /// request. A failure is remembered (no retry every frame) until the next request.
    fn plan_if_needed(&mut self, pose: Pose2, goal: Pose2) {
        if self.planner.is_none() {
            return;
        }
        // A background answer to the request still awaited (older answers are stale).
        let mut arrived = None;
        if let Some(Planner::Background {
            results, pending, dead, ..
        }) = self.planner.as_mut()
        {
            loop {
                match results.try_recv() {
                    Ok(r) if Some(r.id) == *pending => {
                        *pending = None;
                        arrived = Some(r.plan);
                    }
                    Ok(_) => {}
                    Err(TryRecvError::Empty) => break,
                    Err(TryRecvError::Disconnected) => {
                        *dead = Some("the planner thread stopped".into());
                        break;
                    }
                }
            }
        }
        if let Some(plan) = arrived {
            self.take_plan(plan);
        }
        let replan = std::mem::take(&mut self.replan_requested);
        let refreshed = std::mem::take(&mut self.map_refreshed);
        if !replan && !refreshed && (!self.path.is_empty() || self.plan_failure.is_some() || self.planning()) {
            return;
        }
        let (start, goal) = (pose.position(), goal.position());
        match self.planner.as_mut() {
            Some(Planner::Inline(map, ws)) => {
                let plan = map.plan(start, goal, ws, None).map(|p| p.waypoints);
                self.take_plan(plan);
            }
            Some(Planner::Background {
                map,
                requests,
                pending,
                next_id,
                dead,
                ..
            }) => {
                *next_id += 1;
                let req = PlanRequest {
                    id: *next_id,
                    map: Arc::clone(map),
                    start,
                    goal,
                };
                match requests.try_send(req) {
                    Ok(()) => *pending = Some(*next_id),
                    // Full: the thread is busy with older requests; ask again next frame.
                    Err(mpsc::TrySendError::Full(_)) => {
                        self.replan_requested |= replan;
                        self.map_refreshed |= refreshed;
                    }
                    Err(mpsc::TrySendError::Disconnected(_)) => {
                        *dead = Some("the planner thread stopped".into());
                    }
                }
                // The path being replaced is for the old request; drive by the local policy
                // until the new one arrives.
                if replan {
                    self.path.clear();
                }
            }
            None => {}
        }
    }

    /// Whether the follower found the robot off its path or the path blocked since the last
    /// call (the planner should plan again). Reading it clears it.
    pub fn take_replan_request(&mut self) -> bool {
        std::mem::take(&mut self.replan_requested)
    }

    /// A fault elsewhere (a task died, a sensor went quiet): the robot stops until cleared.
    /// Whether the pose is good enough to drive to a goal on. While it is not, goals wait
    /// (`Blocker::LocalizationLost`); the operator can still drive by hand.
    pub fn set_localized(&mut self, localized: bool) {
        self.localized = localized;
    }

    pub fn set_fault(&mut self, fault: Option<String>) {
        self.fault = fault;
    }

    /// Applies an operator command. Returns a message for the log when it was refused.
    pub fn handle(&mut self, cmd: &Command, now_s: f64) -> Option<String> {
        match cmd {
            Command::EStop(on) => {
                self.estop = *on;
                self.teleop = None;
            }
            Command::Teleop(v) => self.teleop = Some((now_s, *v)),
            Command::SetGoal(g) => {
                self.goal = Some(*g);
                self.path.clear();
                self.plan_failure = None;
                self.rb.reset();
                if let Some(il) = &mut self.il {
                    il.reset();
                }
            }
            Command::CancelGoal => {
                self.goal = None;
                self.path.clear();
            }
            Command::SetLocalPolicy(kind) => {
                if *kind == LocalPolicyKind::Il && self.il.is_none() {
                    return Some("MORP-IL has no model loaded; staying on MORP-RB".into());
                }
                if *kind != self.local {
                    // Switched on mid-run: the policy warm-starts its history from the next
                    // frame and the command actually in effect (see `MorpIl::decide`).
                    if let Some(il) = &mut self.il {
                        il.reset();
                    }
                    self.rb.reset();
                }
                self.local = *kind;
            }
            Command::SetMaxStepMm(mm) => {
                let mut p = self.morp_params.clone();
                p.max_step_mm = *mm;
                if let Err(e) = p.validate() {
                    return Some(format!("step limit refused: {e}"));
                }
                self.morp_params = p;
                // Rebuilt with the new threshold on the next frame.
                self.scanner = None;
            }
            Command::SetSlamMode(_)
            | Command::SetInitialPose(_)
            | Command::SetRecording(_)
            | Command::Bookmark(_)
            | Command::Quit => {}
        }
        None
    }

    fn scan(&mut self, frame: &DepthFrame) -> Result<(), MorpError> {
        let rebuild = match &self.scanner {
            Some((_, intr, mount)) => *intr != frame.intrinsics || *mount != frame.mount,
            None => true,
        };
        if rebuild {
            let s = MorpScanner::new(&frame.intrinsics, &frame.mount, &self.morp_params)?;
            self.scanner = Some((s, frame.intrinsics, frame.mount));
        }
        if let Some((s, _, _)) = &self.scanner {
            s.scan(&frame.image, &mut self.morp)?;
        }
        Ok(())
    }

    /// One decision on a new frame. `pose` is the robot in the goal's frame.
    pub fn decide_frame(&mut self, frame: &DepthFrame, pose: Pose2, velocity: VelocityCommand, now_s: f64) -> Decision {
        let dt_s = self.last_decision_s.map(|t| now_s - t).unwrap_or(0.0);
        self.last_decision_s = Some(now_s);
        let scanned = self.scan(frame);
        let lanes = self.lane_views();
        let (want, commander, blocker) = if let Err(e) = scanned {
            (
                VelocityCommand::STOP,
                Commander::Idle,
                Blocker::Fault(format!("MORP: {e}")),
            )
        } else {
            self.arbitrate(pose, velocity, now_s, dt_s)
        };
        // Every path to the wheels goes through the robot's limits; stops are immediate.
        let cmd = if want == VelocityCommand::STOP {
            want
        } else {
            limit_command(want, self.last_cmd, dt_s.max(0.0), &self.cfg.robot)
        };
        self.last_cmd = cmd;
        Decision {
            cmd,
            commander,
            blocker,
            lanes,
        }
    }

    fn arbitrate(
        &mut self,
        pose: Pose2,
        velocity: VelocityCommand,
        now_s: f64,
        dt_s: f64,
    ) -> (VelocityCommand, Commander, Blocker) {
        if let Some(f) = &self.fault {
            return (VelocityCommand::STOP, Commander::Idle, Blocker::Fault(f.clone()));
        }
        if let Some(Planner::Background { dead: Some(f), .. }) = &self.planner {
            return (VelocityCommand::STOP, Commander::Idle, Blocker::Fault(f.clone()));
        }
        if self.estop {
            return (VelocityCommand::STOP, Commander::Idle, Blocker::EStop);
        }
        if let Some((t, v)) = self.teleop {
            let age = now_s - t;
            // The console shows the same timeout (`console.teleop_timeout_s`): one setting.
            let timeout = self.cfg.console.teleop_timeout_s;
            if age <= timeout {
                // Full command for the first half of the timeout, then a linear fade to zero.
                let k = if age <= timeout / 2.0 {
                    1.0
                } else {
                    2.0 * (timeout - age) / timeout
                };
                let mut cmd = VelocityCommand::new(v.linear_mps * k, v.angular_radps * k);
                let ahead = self.central_range_m();
                if cmd.linear_mps > 0.0 && ahead.is_some_and(|r| r < self.cfg.autonomy.teleop_guard_m) {
                    cmd.linear_mps = 0.0;
                    return (cmd, Commander::Teleop, Blocker::Blocked);
                }
                return (cmd, Commander::Teleop, Blocker::None);
            }
            self.teleop = None;
        }
        let Some(goal) = self.goal else {
            return (VelocityCommand::STOP, Commander::Idle, Blocker::NoGoal);
        };
        if !self.localized {
            return (VelocityCommand::STOP, Commander::Idle, Blocker::LocalizationLost);
        }
        if pose.distance_to(&goal) <= self.cfg.autonomy.goal_tolerance_m {
            self.goal = None;
            self.path.clear();
            return (VelocityCommand::STOP, Commander::Idle, Blocker::GoalReached);
        }
        self.plan_if_needed(pose, goal);
        // With a global path, the follower drives until MORP sees something close ahead; the
        // local policy then steers towards the follower's pursuit point.
        let mut local_target = goal.position();
        if !self.path.is_empty() {
            let obstacle_ahead_m = self.obstacle_ahead_m();
            let input = FollowerInput {
                dt_s,
                morp: MorpReport { obstacle_ahead_m },
                map: self.planner.as_ref().map(Planner::map),
            };
            let out = follow(&mut self.follower, &pose, &self.path, &input, &self.cfg.follower);
            match out.status {
                FollowerStatus::Following => return (out.cmd, Commander::PathFollower, Blocker::None),
                FollowerStatus::Arrived => {
                    if let Some(last) = self.path.last() {
                        local_target = *last;
                    }
                }
                FollowerStatus::Strayed { .. } | FollowerStatus::Blocked { .. } => {
                    self.replan_requested = true;
                    return (out.cmd, Commander::PathFollower, Blocker::None);
                }
                FollowerStatus::LocalPolicy { .. } | FollowerStatus::NoPath => {
                    if let Some(t) = out.target {
                        local_target = t;
                    }
                }
            }
        }
        let goal_in_robot = pose.inverse().transform_point(local_target);
        let input = PolicyInput {
            lanes: &self.morp.lanes,
            goal_in_robot,
            velocity_now: velocity,
            last_command: self.last_cmd,
            dt_s,
        };
        let (cmd, who) = match (self.local, self.il.as_mut()) {
            (LocalPolicyKind::Il, Some(il)) => (il.decide(&input), Commander::MorpIl),
            _ => (self.rb.decide(&input), Commander::MorpRb),
        };
        self.follower.note_command(cmd);
        let blocker =
            if cmd == VelocityCommand::STOP && self.morp.lanes.iter().all(|l| l.dead_end.reason != MorpStop::Free) {
                Blocker::Blocked
            } else {
                Blocker::None
            };
        (cmd, who, blocker)
    }

    /// The nearest obstacle or drop in the lanes within the robot's width, meters.
    fn obstacle_ahead_m(&self) -> Option<f64> {
        let half = self.cfg.robot.footprint_width_m / 2.0;
        self.morp
            .lanes
            .iter()
            .filter(|l| {
                l.offset_m.abs() <= half
                    && matches!(l.dead_end.reason, MorpStop::ObstacleRising | MorpStop::StepDownOrHole)
            })
            .map(|l| l.dead_end.range_m)
            .min_by(|a, b| a.total_cmp(b))
    }

    /// The nearest dead-end of the lanes within the robot's width, meters.
    fn central_range_m(&self) -> Option<f64> {
        let half = self.cfg.robot.footprint_width_m / 2.0;
        self.morp
            .lanes
            .iter()
            .filter(|l| l.offset_m.abs() <= half)
            .map(|l| l.dead_end.range_m)
            .min_by(|a, b| a.total_cmp(b))
    }

    fn lane_views(&self) -> Vec<LaneView> {
        self.morp
            .lanes
            .iter()
            .map(|l| LaneView {
                range_m: l.dead_end.range_m,
                lateral_m: l.dead_end.lateral_m,
                stop: match l.dead_end.reason {
                    MorpStop::ObstacleRising => LaneStop::Obstacle,
                    MorpStop::StepDownOrHole => LaneStop::Drop,
                    MorpStop::InvalidOrTooClose | MorpStop::Occluded => LaneStop::Invalid,
                    MorpStop::Free => LaneStop::Free,
                },
                column_px: 0.0,
                row_px: l.dead_end.row.map(|r| r as f64).unwrap_or(0.0),
            })
            .collect()
    }
}

impl Autonomy {
    /// [`Controller::decide`] with everything the decision produced (lanes, commander,
    /// blocker), for callers that record or show it. The first decision adopts `state.goal`
    /// when no goal was set.
    pub fn decide_state(&mut self, frame: &DepthFrame, state: &RobotState) -> Decision {
        if self.goal.is_none() && self.last_decision_s.is_none() {
            self.goal = state.goal;
        }
        self.decide_frame(frame, state.pose, state.velocity, state.stamp_s)
    }
}

impl Controller for Autonomy {
    fn decide(&mut self, frame: &DepthFrame, state: &RobotState) -> VelocityCommand {
        self.decide_state(frame, state).cmd
    }

    /// MORP's lane samples are all this controller reads of a frame.
    fn depth_pixels(&mut self, intrinsics: &Intrinsics, mount: &CameraMount) -> Option<Vec<u32>> {
        MorpScanner::new(intrinsics, mount, &self.morp_params)
            .ok()
            .map(|s| s.pixel_indices().collect())
    }
}

/// A goal point in the robot frame, for tests and tools.
pub fn goal_in_robot(pose: Pose2, goal: Pose2) -> Point2<f64> {
    pose.inverse().transform_point(goal.position())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::recorder::synth::depth_frame;
    use crate::nav::grid::{Cell, CellState, MapLimits, OccupancyGrid};
    use crate::nav::planner::PlannerParams;

    /// A 6 x 6 m room with a wall across the middle, open at its right end.
    fn room() -> PlanningMap {
        let lim = MapLimits::new(120, 120, 0.05, 0.0, 0.0);
        let mut g = OccupancyGrid::new(lim, CellState::Free);
        for col in 0..90 {
            for row in 58..62 {
                g.set(Cell::new(col, row), CellState::Occupied);
            }
        }
        PlanningMap::new(g, &PlannerParams::default())
    }

    fn stack() -> Autonomy {
        let mut a = Autonomy::new(&Config::default()).unwrap();
        a.handle(&Command::SetGoal(Pose2::new(1.0, 5.0, 0.0)), 0.0);
        a
    }

    #[test]
    fn background_planning_does_not_hold_up_the_frame_and_matches_inline() {
        let start = Pose2::new(1.0, 1.0, 0.0);
        let frame = depth_frame(0.0, 64, 48, 3.0);
        let mut inline = stack();
        inline.set_planning_map(Some(room()));
        inline.decide_frame(&frame, start, VelocityCommand::STOP, 0.0);
        assert!(!inline.path().is_empty(), "{:?}", inline.plan_failure());

        let mut bg = stack();
        bg.set_planning_map_background(room()).unwrap();
        bg.decide_frame(&frame, start, VelocityCommand::STOP, 0.0);
        // The frame was decided without the plan: it is still on its way.
        assert!(bg.planning());
        assert!(bg.path().is_empty());
        let mut t = 0.0;
        for _ in 0..1000 {
            if !bg.path().is_empty() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(2));
            t += 0.033;
            bg.decide_frame(&frame, start, VelocityCommand::STOP, t);
        }
        assert!(!bg.planning());
        assert_eq!(bg.path(), inline.path(), "the same planner on the same map");
    }

    /// Decides on `frame` until the background planner has answered (or 2 s pass).
    fn until_planned(a: &mut Autonomy, frame: &DepthFrame, pose: Pose2, t: &mut f64) {
        for _ in 0..1000 {
            *t += 0.033;
            a.decide_frame(frame, pose, VelocityCommand::STOP, *t);
            if !a.planning() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
    }

    #[test]
    fn a_refreshed_map_replans_the_goal_and_keeps_the_path_until_the_new_one_arrives() {
        let start = Pose2::new(1.0, 1.0, 0.0);
        let frame = depth_frame(0.0, 64, 48, 3.0);
        // The wall closed all the way: no path.
        let lim = MapLimits::new(120, 120, 0.05, 0.0, 0.0);
        let mut closed = OccupancyGrid::new(lim, CellState::Free);
        for col in 0..120 {
            for row in 58..62 {
                closed.set(Cell::new(col, row), CellState::Occupied);
            }
        }
        let mut a = stack();
        a.set_planning_map_background(PlanningMap::new(closed, &PlannerParams::default()))
            .unwrap();
        let mut t = 0.0;
        a.decide_frame(&frame, start, VelocityCommand::STOP, t);
        until_planned(&mut a, &frame, start, &mut t);
        assert!(a.path().is_empty());
        assert!(a.plan_failure().is_some());
        // A newer map shows the opening: the same goal is planned again on it.
        a.refresh_planning_map(Arc::new(room())).unwrap();
        assert!(a.plan_failure().is_none());
        until_planned(&mut a, &frame, start, &mut t);
        let first = a.path().to_vec();
        assert!(!first.is_empty(), "{:?}", a.plan_failure());
        // Refreshing again keeps the path while the new plan is on its way.
        a.refresh_planning_map(Arc::new(room())).unwrap();
        t += 0.033;
        a.decide_frame(&frame, start, VelocityCommand::STOP, t);
        assert!(a.planning(), "a new plan was asked for");
        assert_eq!(a.path(), &first[..], "the old path is followed meanwhile");
        until_planned(&mut a, &frame, start, &mut t);
        assert_eq!(a.path(), &first[..], "same map, same path");
        // Without a goal, a refresh asks for nothing.
        a.handle(&Command::CancelGoal, t);
        a.refresh_planning_map(Arc::new(room())).unwrap();
        a.decide_frame(&frame, start, VelocityCommand::STOP, t + 0.033);
        assert!(!a.planning());
    }

    #[test]
    fn an_unlocalized_pose_holds_the_goal_but_not_the_teleop() {
        let mut a = stack();
        let frame = depth_frame(0.0, 64, 48, 3.0);
        let start = Pose2::new(1.0, 1.0, 0.0);
        a.set_localized(false);
        let d = a.decide_frame(&frame, start, VelocityCommand::STOP, 0.0);
        assert_eq!(d.cmd, VelocityCommand::STOP);
        assert_eq!(d.blocker, Blocker::LocalizationLost);
        assert!(a.goal().is_some(), "the goal waits");
        a.handle(&Command::Teleop(VelocityCommand::new(0.0, 0.5)), 0.05);
        let d = a.decide_frame(&frame, start, VelocityCommand::STOP, 0.066);
        assert_eq!(d.commander, Commander::Teleop);
        assert!(d.cmd.angular_radps > 0.0);
        a.set_localized(true);
        let d = a.decide_frame(&frame, start, VelocityCommand::STOP, 2.0);
        assert_ne!(d.blocker, Blocker::LocalizationLost);
        assert!(d.cmd.linear_mps > 0.0 || d.cmd.angular_radps != 0.0, "{d:?}");
    }

    #[test]
    fn a_dead_planner_thread_stops_the_robot() {
        let (req_tx, _req_rx) = mpsc::sync_channel(1);
        let (res_tx, res_rx) = mpsc::sync_channel(1);
        drop(res_tx);
        let mut a = stack();
        a.planner = Some(Planner::Background {
            map: Arc::new(room()),
            requests: req_tx,
            results: res_rx,
            pending: None,
            next_id: 0,
            dead: None,
        });
        let frame = depth_frame(0.0, 64, 48, 3.0);
        let start = Pose2::new(1.0, 1.0, 0.0);
        a.decide_frame(&frame, start, VelocityCommand::STOP, 0.0);
        let d = a.decide_frame(&frame, start, VelocityCommand::new(0.1, 0.0), 0.033);
        assert_eq!(d.cmd, VelocityCommand::STOP);
        assert!(
            matches!(&d.blocker, Blocker::Fault(f) if f.contains("planner")),
            "{:?}",
            d.blocker
        );
    }
}
