//! Rollouts in the simulator that produce labelled demonstrations: the expert driving alone
//! (demonstrations at scale, no human needed) and DAgger (the student drives, the expert labels).
//!
//! A rollout is one benchmark-style episode run by the lockstep runner with the full control
//! stack ([`Autonomy`]), whose local-policy slot holds a [`LabellingPolicy`]: at every decision it
//! records the state the student sees (MORP lanes, goal in `base_link`, the command in effect)
//! with the privileged expert's command for that state, and executes either the expert's command
//! (probability `beta`, or always without a student) or the student's. As in the paper's DAgger,
//! every visited state gets the expert's label, whoever drove.

use std::sync::{Arc, Mutex};

use anyhow::Context;
use rand::{Rng, SeedableRng};

use crate::app::autonomy::Autonomy;
use crate::app::bench_nav::suites::Episode;
use crate::app::episode::{run_episode, Controller, EpisodeParams, EpisodeResult, RobotState, SensorBatch};
use crate::app::telemetry::{Command, LocalPolicyKind};
use crate::config::{Config, RobotConfig};
use crate::hw::sim::simulator::Simulator;
use crate::hw::{Clock, DepthFrame, VelocityCommand};
use crate::nav::depth::{CameraMount, Intrinsics};
use crate::nav::geom::Pose2;
use crate::nav::policy::il::{IlNet, LayoutSpec, MemoryInput, MemorySpec, MorpIl};
use crate::nav::policy::rb::{MorpRb, RbParams};
use crate::nav::policy::{limit_command, LocalPolicy, PolicyInput};

use super::demos::{NativeDemoWriter, NativeRow};
use super::expert::{ExpertView, PrivilegedExpert};

/// Who labels the states a rollout visits.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Labels {
    /// What the privileged expert plans on.
    pub view: ExpertView,
    /// States whose nearest lane dead-end or side sector (the obstacle memory's, with a memory
    /// layout) is nearer than this, meters, are labelled by MORP-RB (the configuration's
    /// parameters, fed every step) instead of the expert: RB's decisions there are a function of
    /// what the student sees. 0: never.
    pub rb_near_m: f64,
    /// The labelling RB's `blocked_range_m` instead of the configuration's: a teacher that
    /// turns away earlier leaves the student margin for its own errors.
    pub rb_blocked_range_m: Option<f64>,
}

impl Labels {
    /// The parameters of the labelling MORP-RB: the configuration's, with `rb_blocked_range_m`.
    pub fn rb_params(&self, cfg: &Config) -> anyhow::Result<RbParams> {
        let mut p = cfg.rb.clone();
        if let Some(m) = self.rb_blocked_range_m {
            p.blocked_range_m = m;
            p.validate()
                .with_context(|| format!("the labelling MORP-RB's blocked range {m} m"))?;
        }
        Ok(p)
    }
}

#[derive(Debug)]
struct LabelCell {
    t_s: f64,
    label: VelocityCommand,
    writer: NativeDemoWriter,
    student_steps: u64,
    expert_steps: u64,
    /// Rows labelled by MORP-RB.
    rb_labels: u64,
}

/// The local policy of a rollout: records (state, expert label), executes expert or student.
struct LabellingPolicy {
    student: Option<MorpIl>,
    beta: f64,
    rng: rand_chacha::ChaCha8Rng,
    robot: RobotConfig,
    cell: Arc<Mutex<LabelCell>>,
    /// What a native-memory student sees, recorded whoever drives.
    memory: Option<(MemorySpec, MemoryInput)>,
    /// MORP-RB labels the states nearer than this to an obstacle (`Labels::rb_near_m`).
    rb: Option<(MorpRb, f64)>,
}

impl LocalPolicy for LabellingPolicy {
    fn name(&self) -> &'static str {
        "dagger"
    }

    fn decide(&mut self, input: &PolicyInput) -> VelocityCommand {
        let Ok(mut cell) = self.cell.lock() else {
            return VelocityCommand::STOP;
        };
        let mut label = cell.label;
        let ranges: Vec<f64> = input.lanes.iter().map(|l| l.dead_end.range_m).collect();
        let t = cell.t_s;
        let (seen_m, sectors_m): (&[f64], &[f64]) = match &mut self.memory {
            Some((spec, m)) => {
                m.update(spec, input);
                (&m.seen_m, &m.sectors_m)
            }
            None => (&[], &[]),
        };
        if let Some((rb, near_m)) = &mut self.rb {
            // RB decides every step, so its memory and hysteresis follow the whole run. Its label
            // is its command after the robot's acceleration limits, from the command in effect:
            // labelling what it wants before them (a full reversal where the limit allows a step)
            // gave students of 0.894 and 0.865 on paper-static, against 0.890 and 0.923 for these
            // limited labels (session 14, README).
            let rb_cmd = rb.decide(input);
            let lanes_m: &[f64] = if seen_m.is_empty() { &ranges } else { seen_m };
            let clearance_m = super::demos::nearest_finite_m(lanes_m.iter().chain(sectors_m).copied());
            if clearance_m < *near_m {
                label = rb_cmd;
                cell.rb_labels += 1;
            }
        }
        cell.writer.push(&NativeRow {
            t_s: t,
            goal_in_robot: input.goal_in_robot,
            cmd: input.last_command,
            label,
            ranges_m: &ranges,
            seen_m,
            sectors_m,
        });
        // The student decides every step (its history must see every state), even when the
        // expert's command is the one executed.
        let student = self.student.as_mut().map(|s| s.decide(input));
        let expert_drives = student.is_none() || self.rng.random::<f64>() < self.beta;
        if expert_drives {
            cell.expert_steps += 1;
            limit_command(label, input.last_command, input.dt_s, &self.robot)
        } else {
            cell.student_steps += 1;
            student.unwrap_or(VelocityCommand::STOP)
        }
    }

    fn reset(&mut self) {
        if let Some(s) = &mut self.student {
            s.reset();
        }
        if let Some((_, m)) = &mut self.memory {
            m.clear();
        }
        if let Some((rb, _)) = &mut self.rb {
            rb.reset();
        }
    }
}

/// The episode controller of a rollout.
pub struct RolloutController {
    stack: Autonomy,
    expert: PrivilegedExpert,
    cell: Arc<Mutex<LabelCell>>,
}

impl Controller for RolloutController {
    fn on_sensors(&mut self, batch: &SensorBatch<'_>, true_pose: Pose2) {
        self.stack.on_sensors(batch, true_pose);
    }

    fn observe_truth(&mut self, sim: &Simulator) {
        self.expert.observe(sim);
        let label = self.expert.label();
        if let Ok(mut c) = self.cell.lock() {
            c.t_s = sim.now_s();
            c.label = label;
        }
    }

    fn decide(&mut self, frame: &DepthFrame, state: &RobotState) -> VelocityCommand {
        self.stack.decide(frame, state)
    }

    fn pose_estimate(&self, true_pose: Pose2) -> Pose2 {
        self.stack.pose_estimate(true_pose)
    }

    fn depth_pixels(&mut self, intrinsics: &Intrinsics, mount: &CameraMount) -> Option<Vec<u32>> {
        self.stack.depth_pixels(intrinsics, mount)
    }
}

/// What one rollout produced.
pub struct Rollout {
    pub result: EpisodeResult,
    pub demo: NativeDemoWriter,
    pub student_steps: u64,
    pub expert_steps: u64,
    /// Rows labelled by MORP-RB (`Labels::rb_near_m`).
    pub rb_labels: u64,
}

/// Runs one labelled episode. `student` drives with probability `1 - beta` (with no student the
/// expert always drives). `record` is the layout the demonstration is for: with a memory, the
/// rows also hold the memory's inputs. `labels` says who labels.
pub fn rollout(
    cfg: &Config,
    ep: &Episode,
    student: Option<&IlNet>,
    beta: f64,
    params: &EpisodeParams,
    record: &LayoutSpec,
    labels: &Labels,
) -> anyhow::Result<Rollout> {
    let mut cfg = cfg.clone();
    cfg.sim.seed = ep.seed;
    let mut sim = Simulator::new(&cfg, ep.scenario.clone())?;
    let cell = Arc::new(Mutex::new(LabelCell {
        t_s: 0.0,
        label: VelocityCommand::STOP,
        writer: NativeDemoWriter::new(cfg.morp.lanes, record.sectors()),
        student_steps: 0,
        expert_steps: 0,
        rb_labels: 0,
    }));
    let student = student
        .map(|net| MorpIl::new(net.clone(), cfg.robot.clone(), cfg.morp.lanes))
        .transpose()?;
    let policy = LabellingPolicy {
        student,
        beta,
        rng: rand_chacha::ChaCha8Rng::seed_from_u64(ep.seed ^ 0x9e37_79b9_7f4a_7c15),
        robot: cfg.robot.clone(),
        cell: cell.clone(),
        memory: record
            .memory
            .clone()
            .filter(|_| record.sectors() > 0)
            .map(|m| (m, MemoryInput::default())),
        rb: if labels.rb_near_m > 0.0 {
            Some((
                MorpRb::new(labels.rb_params(&cfg)?, cfg.robot.clone())?,
                labels.rb_near_m,
            ))
        } else {
            None
        },
    };
    let mut stack = Autonomy::new(&cfg)?;
    stack.set_il_policy(Box::new(policy));
    if let Some(refused) = stack.handle(&Command::SetLocalPolicy(LocalPolicyKind::Il), 0.0) {
        anyhow::bail!("{refused}");
    }
    let expert = PrivilegedExpert::new(
        &ep.scenario.world,
        ep.scenario.start,
        ep.goal.position(),
        &cfg.robot,
        cfg.expert.params(labels.view, &cfg.camera),
    );
    let mut ctl = RolloutController {
        stack,
        expert,
        cell: cell.clone(),
    };
    let result = run_episode(&mut sim, &mut ctl, Some(ep.goal), params);
    drop(ctl);
    let cell = Arc::try_unwrap(cell)
        .map_err(|_| anyhow::anyhow!("rollout state still shared"))?
        .into_inner()
        .map_err(|_| anyhow::anyhow!("rollout state poisoned"))?;
    Ok(Rollout {
        result,
        demo: cell.writer,
        student_steps: cell.student_steps,
        expert_steps: cell.expert_steps,
        rb_labels: cell.rb_labels,
    })
}

/// Runs rollouts of `episodes` on up to `jobs` threads, in order of the input.
#[allow(clippy::too_many_arguments)]
pub fn rollouts(
    cfg: &Config,
    episodes: &[Episode],
    student: Option<&IlNet>,
    beta: f64,
    params: &EpisodeParams,
    jobs: usize,
    record: &LayoutSpec,
    labels: &Labels,
    progress: &(dyn Fn(usize, &Rollout) + Sync),
) -> anyhow::Result<Vec<Rollout>> {
    let jobs = jobs.clamp(1, 16);
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Mutex<Vec<Option<anyhow::Result<Rollout>>>> = Mutex::new((0..episodes.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(ep) = episodes.get(i) else { break };
                let r = rollout(cfg, ep, student, beta, params, record, labels);
                if let Ok(r) = &r {
                    progress(i, r);
                }
                if let Ok(mut all) = results.lock() {
                    all[i] = Some(r);
                }
            });
        }
    });
    results
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a rollout thread panicked"))?
        .into_iter()
        .enumerate()
        .map(|(i, r)| r.unwrap_or_else(|| Err(anyhow::anyhow!("rollout {i} did not run"))))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::bench_nav::suites::build_suite;
    use crate::app::episode::Outcome;
    use std::path::Path;

    #[test]
    fn the_expert_alone_reaches_the_goal_and_labels_every_decision() {
        let cfg = Config::default();
        let eps = build_suite("paper-dynamic", 7, Some(1), Path::new("../shared/data")).unwrap();
        let params = EpisodeParams {
            platform_factor: 0.0,
            ..EpisodeParams::default()
        };
        let r = rollout(
            &cfg,
            &eps[0],
            None,
            1.0,
            &params,
            &LayoutSpec::native(1, cfg.morp.lanes),
            &Labels::default(),
        )
        .unwrap();
        assert_eq!(r.result.outcome, Outcome::Success, "{:?}", r.result.contact);
        assert!(r.demo.rows() > 100);
        assert_eq!(r.student_steps, 0);
        assert_eq!(r.expert_steps as usize, r.demo.rows());
    }

    #[test]
    fn a_fixed_latency_paces_a_rollout_and_it_repeats_exactly() {
        let cfg = Config::default();
        let eps = build_suite("paper-dynamic", 7, Some(1), Path::new("../shared/data")).unwrap();
        let spec = LayoutSpec::native(1, cfg.morp.lanes);
        let run = |fixed_latency_s| {
            let params = EpisodeParams {
                fixed_latency_s,
                max_time_s: 20.0,
                ..EpisodeParams::default()
            };
            rollout(&cfg, &eps[0], None, 1.0, &params, &spec, &Labels::default()).unwrap()
        };
        let rate = |r: &Rollout| r.demo.rows() as f64 / r.result.sim_s;
        // 50 ms a decision: the controller is still busy when the next 30 Hz frame comes, so
        // it takes every second one (15 Hz), whatever this machine measured.
        let slow = run(Some(0.05));
        assert!((14.0..16.0).contains(&rate(&slow)), "{} Hz", rate(&slow));
        assert_eq!(slow.demo.text(), run(Some(0.05)).demo.text());
        // No delay: every frame.
        let instant = run(Some(0.0));
        assert!(rate(&instant) > 28.0, "{} Hz", rate(&instant));
    }

    #[test]
    fn morp_rb_labels_the_states_near_obstacles_when_asked() {
        let cfg = Config::default();
        let mut eps = build_suite("paper-dynamic", 7, Some(1), Path::new("../shared/data")).unwrap();
        // A 2 m wall 1.1 m ahead of the start, across the route: the robot must turn along it.
        let start = eps[0].scenario.start;
        let (s, c) = start.yaw_rad.sin_cos();
        eps[0].scenario.world.boxes.push(crate::hw::sim::world::BoxObstacle {
            center_x_m: start.x_m + 1.1 * c,
            center_y_m: start.y_m + 1.1 * s,
            yaw_rad: start.yaw_rad,
            size_x_m: 0.3,
            size_y_m: 2.0,
            height_m: 0.8,
            base_z_m: 0.0,
        });
        let params = EpisodeParams {
            platform_factor: 0.0,
            ..EpisodeParams::default()
        };
        let spec = LayoutSpec::native_memory(1, cfg.morp.lanes, MemorySpec::default());
        let labels = Labels {
            view: ExpertView::Observed,
            rb_near_m: 1.0,
            rb_blocked_range_m: None,
        };
        let r = rollout(&cfg, &eps[0], None, 1.0, &params, &spec, &labels).unwrap();
        assert!(
            r.rb_labels > 0 && (r.rb_labels as usize) < r.demo.rows(),
            "{} of {}",
            r.rb_labels,
            r.demo.rows()
        );
        let plain = rollout(&cfg, &eps[0], None, 1.0, &params, &spec, &Labels::default()).unwrap();
        assert_eq!(plain.rb_labels, 0);
        // RB labelling everything: the wall is beyond the configuration's blocked range at the
        // start, so RB labels driving on; with a blocked range past the wall, turning in place.
        let labels = Labels {
            rb_near_m: 100.0,
            ..labels
        };
        let r = rollout(&cfg, &eps[0], None, 1.0, &params, &spec, &labels).unwrap();
        // The fastest forward label of the first second.
        let first_label_v = |r: &Rollout| -> f64 {
            let v = |row: &str| row.split(',').nth(5).unwrap().parse::<f64>().unwrap();
            r.demo.text().lines().skip(1).take(30).map(v).fold(0.0, f64::max)
        };
        assert!(cfg.rb.blocked_range_m < 1.0);
        assert!(first_label_v(&r) > 0.0, "{}", first_label_v(&r));
        let wide = Labels {
            rb_blocked_range_m: Some(1.3),
            ..labels
        };
        let early = rollout(&cfg, &eps[0], None, 1.0, &params, &spec, &wide).unwrap();
        assert_eq!(first_label_v(&early), 0.0);
        // A blocked range the configuration would refuse is refused, naming it.
        let bad = Labels {
            rb_blocked_range_m: Some(-1.0),
            ..labels
        };
        let Err(e) = rollout(&cfg, &eps[0], None, 1.0, &params, &spec, &bad) else {
            panic!("a negative blocked range was accepted")
        };
        assert!(format!("{e:#}").contains("blocked range -1"), "{e:#}");
    }
}
