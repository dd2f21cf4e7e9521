//! MORP-IL: the imitation-learned local policy (the paper's section on MORP-IL).
//!
//! - [`layout`]: the input vector (`[s, o, a]` over H steps), the two encodings (the original
//!   Gazebo network's and our native one) and the history window.
//! - [`model`]: the MLP ([`IlNet`], candle), its safetensors format with the layout in the
//!   metadata.
//! - [`MorpIl`]: the [`LocalPolicy`] on MORP lanes (native layout), which the control stack
//!   switches to live.
//!
//! Training (behaviour cloning, the privileged expert, DAgger) and the original network's
//! Gazebo-camera controller live in `app` (`app::train`, `app::il_original`) since they drive the
//! simulator; this module only decides.

pub mod layout;
pub mod memory_input;
pub mod model;

pub use layout::{History, InputLayout, LayoutError, LayoutSpec, MemorySpec, Step};
pub use memory_input::MemoryInput;
pub use model::{IlNet, ModelError, ModelMeta, PredictScratch};

use crate::config::RobotConfig;
use crate::hw::VelocityCommand;
use crate::nav::policy::{limit_command, LocalPolicy, PolicyInput};

/// The `[il]` config section.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IlParams {
    /// The native MORP-IL model the console and `run` load (relative paths from the working
    /// directory). Missing or unfit, MORP-IL is unavailable and MORP-RB drives.
    pub model: std::path::PathBuf,
}

impl Default for IlParams {
    fn default() -> Self {
        Self {
            model: std::path::PathBuf::from("models/morp-il-native.safetensors"),
        }
    }
}

impl IlParams {
    pub fn validate(&self) -> Result<(), crate::config::ConfigError> {
        if self.model.as_os_str().is_empty() {
            return Err(crate::config::ConfigError::Invalid {
                key: "il.model".into(),
                value: "\"\"".into(),
                rule: "must name a model file".into(),
            });
        }
        Ok(())
    }
}

/// Why a model cannot drive this robot.
#[derive(Debug, thiserror::Error)]
pub enum IlError {
    #[error(
        "model has the {found} input layout; the MORP-IL policy on MORP lanes needs `native` or \
         `native-memory` (the original network runs only with `--policy il-original`)"
    )]
    Layout { found: &'static str },
    #[error("model reads {model} lanes but MORP is configured with {morp} (morp.lanes)")]
    Lanes { model: usize, morp: usize },
}

/// A network with its history window: push one encoded step, get the network's (v, omega).
/// Shared by [`MorpIl`] and the original network's Gazebo controller.
#[derive(Debug, Clone)]
pub struct IlRunner {
    net: IlNet,
    history: History,
    input: Vec<f32>,
    scratch: PredictScratch,
}

impl IlRunner {
    pub fn new(net: IlNet) -> Self {
        Self {
            net,
            history: History::default(),
            input: Vec::new(),
            scratch: PredictScratch::default(),
        }
    }

    pub fn net(&self) -> &IlNet {
        &self.net
    }

    /// The raw network input of the last step.
    pub fn last_input(&self) -> &[f32] {
        &self.input
    }

    /// Forgets the history (the next step warm-starts it).
    pub fn reset(&mut self) {
        self.history.clear();
    }

    /// Appends `step` and runs the network on the window: `(v, omega)`, unclamped, or why the
    /// input did not fit.
    pub fn step(&mut self, step: Step) -> Result<[f32; 2], String> {
        let spec = &self.net.meta().input;
        self.history.push(step, spec.history);
        let window = self.history.window();
        spec.encode(&window, &mut self.input).map_err(|e| e.to_string())?;
        self.net
            .predict(&self.input, &mut self.scratch)
            .map_err(|e| e.to_string())
    }
}

/// The MORP-IL local policy.
#[derive(Debug, Clone)]
pub struct MorpIl {
    runner: IlRunner,
    robot: RobotConfig,
    /// The obstacle memory (native-memory models only).
    memory: Option<MemoryInput>,
    /// Set when a decision could not be made (the robot was stopped), cleared by the next one.
    last_error: Option<String>,
}

impl MorpIl {
    /// `morp_lanes` is the lane count MORP is configured with; the model must read as many.
    pub fn new(net: IlNet, robot: RobotConfig, morp_lanes: usize) -> Result<Self, IlError> {
        let spec = &net.meta().input;
        if !matches!(spec.layout, InputLayout::Native | InputLayout::NativeMemory) {
            return Err(IlError::Layout {
                found: spec.layout.as_str(),
            });
        }
        if spec.lanes != morp_lanes {
            return Err(IlError::Lanes {
                model: spec.lanes,
                morp: morp_lanes,
            });
        }
        let memory = (spec.layout == InputLayout::NativeMemory).then(MemoryInput::default);
        Ok(Self {
            runner: IlRunner::new(net),
            robot,
            memory,
            last_error: None,
        })
    }

    pub fn net(&self) -> &IlNet {
        self.runner.net()
    }

    /// The raw network input of the last decision (what DAgger labels).
    pub fn last_input(&self) -> &[f32] {
        self.runner.last_input()
    }

    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }

    /// The network's wanted command for `input`, before the robot's limits (updates the
    /// history), never backwards. `None` when the input does not fit the model.
    pub fn wanted(&mut self, input: &PolicyInput) -> Option<VelocityCommand> {
        let spec = &self.runner.net().meta().input;
        let step = match (&mut self.memory, &spec.memory) {
            (Some(m), Some(ms)) => {
                m.update(ms, input);
                spec.native_memory_step(
                    m.seen_m.iter().copied(),
                    m.sectors_m.iter().copied(),
                    input.goal_in_robot,
                    input.last_command,
                )
            }
            _ => spec.native_step(input.lanes, input.goal_in_robot, input.last_command),
        };
        match self.runner.step(step) {
            Ok([v, w]) => {
                self.last_error = None;
                // Never backwards: the expert's commands never reverse (its candidates are
                // 0..max forward) and the camera sees only ahead, so a negative v is the
                // network extrapolating; on paper-static it backed blind into boxes.
                Some(VelocityCommand::new((v as f64).max(0.0), w as f64))
            }
            Err(e) => {
                self.last_error = Some(e);
                None
            }
        }
    }
}

impl LocalPolicy for MorpIl {
    fn name(&self) -> &'static str {
        "morp-il"
    }

    /// Decides from the newest lanes. The first decision after [`LocalPolicy::reset`] (a new
    /// goal, or the policy switched on mid-run) warm-starts the history with the current step and
    /// the command actually in effect, so switching from MORP-RB does not start from zeros.
    fn decide(&mut self, input: &PolicyInput) -> VelocityCommand {
        match self.wanted(input) {
            Some(w) => limit_command(w, input.last_command, input.dt_s, &self.robot),
            None => limit_command(VelocityCommand::STOP, input.last_command, input.dt_s, &self.robot),
        }
    }

    fn reset(&mut self) {
        self.runner.reset();
        if let Some(m) = &mut self.memory {
            m.clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::geom::Point2;
    use crate::nav::morp::{DeadEnd, LaneResult, LaneStop};
    use std::collections::HashMap;

    fn lanes(n: usize, r: f64) -> Vec<LaneResult> {
        (0..n)
            .map(|i| LaneResult {
                offset_m: i as f64 * 0.1,
                dead_end: DeadEnd {
                    range_m: r,
                    lateral_m: 0.0,
                    row: Some(10),
                    reason: LaneStop::Free,
                    ground_samples: 3,
                },
            })
            .collect()
    }

    /// A network whose output is a known function of its input: all hidden weights zero,
    /// biases set so v = 5 (clamped to the robot's max) and omega = -3 (clamped).
    fn constant_net(spec: LayoutSpec) -> IlNet {
        let meta = ModelMeta::original_shape(spec, "test");
        let mut t: HashMap<String, candle_core::Tensor> = IlNet::init_tensors(&meta, 1).unwrap();
        for (name, v) in t.iter_mut() {
            let z = v.zeros_like().unwrap();
            *v = if name == "lin5.bias" {
                candle_core::Tensor::new(&[5.0f32, -3.0], &candle_core::Device::Cpu).unwrap()
            } else {
                z
            };
        }
        IlNet::from_tensors(meta, &t).unwrap()
    }

    #[test]
    fn a_native_memory_model_reads_the_memory_and_forgets_it_on_reset() {
        let robot = RobotConfig::default();
        let spec = LayoutSpec::native_memory(4, 7, MemorySpec::default());
        assert_eq!(spec.input_len(), 4 * (7 + 8 + 5));
        let mut il = MorpIl::new(constant_net(spec), robot, 7).unwrap();
        // An obstacle 0.6 m ahead in every lane, then the lanes see free floor: 0.3 m on, the
        // obstacle is in the blind zone and the memory keeps the lanes at 0.3 m.
        let near = lanes(7, 0.6)
            .into_iter()
            .map(|mut l| {
                l.dead_end.reason = LaneStop::ObstacleRising;
                l.dead_end.lateral_m = l.offset_m;
                l
            })
            .collect::<Vec<_>>();
        let free = lanes(7, 3.0);
        let v = VelocityCommand::new(0.3, 0.0);
        let input = |l: &'static [LaneResult], dt_s: f64| PolicyInput {
            lanes: l,
            goal_in_robot: Point2::new(3.0, 0.0),
            velocity_now: v,
            last_command: v,
            dt_s,
        };
        let near: &'static [LaneResult] = Box::leak(near.into_boxed_slice());
        let free: &'static [LaneResult] = Box::leak(free.into_boxed_slice());
        il.decide(&input(near, 0.0));
        il.decide(&input(free, 1.0));
        let x = il.last_input().to_vec();
        assert_eq!(x.len(), 80);
        // The newest step's lanes (the last 7 of the lane block).
        assert!(x[21..28].iter().all(|&d| (d - 0.3).abs() < 1e-6), "{:?}", &x[21..28]);
        il.reset();
        il.decide(&input(free, 1.0));
        assert!(il.last_input()[..28].iter().all(|&d| d == 3.0));
    }

    #[test]
    fn refuses_models_that_do_not_fit_the_stack() {
        let robot = RobotConfig::default();
        let e = MorpIl::new(constant_net(LayoutSpec::original(4)), robot.clone(), 7).unwrap_err();
        assert!(matches!(e, IlError::Layout { .. }));
        let e = MorpIl::new(constant_net(LayoutSpec::native(4, 7)), robot, 9).unwrap_err();
        assert!(e.to_string().contains("9"), "{e}");
    }

    #[test]
    fn outputs_are_clamped_to_the_robot_and_history_warm_starts() {
        let robot = RobotConfig::default();
        let mut il = MorpIl::new(constant_net(LayoutSpec::native(4, 7)), robot.clone(), 7).unwrap();
        let l = lanes(7, 2.0);
        let last = VelocityCommand::new(0.2, 0.0);
        let input = PolicyInput {
            lanes: &l,
            goal_in_robot: Point2::new(3.0, 0.0),
            velocity_now: last,
            last_command: last,
            dt_s: 10.0,
        };
        let c = il.decide(&input);
        assert_eq!(c, VelocityCommand::new(robot.max_linear_mps, -robot.max_angular_radps));
        // A network that wants to reverse stops instead (the camera sees only ahead).
        let mut back_net = constant_net(LayoutSpec::native(4, 7));
        let mut t = back_net.tensors();
        t.insert(
            "lin5.bias".into(),
            candle_core::Tensor::new(&[-0.2f32, 0.1], &candle_core::Device::Cpu).unwrap(),
        );
        back_net = IlNet::from_tensors(back_net.meta().clone(), &t).unwrap();
        let mut back = MorpIl::new(back_net, robot.clone(), 7).unwrap();
        let w = back.wanted(&input).unwrap();
        assert_eq!(w.linear_mps, 0.0);
        assert!((w.angular_radps - 0.1).abs() < 1e-6);
        // Warm start: the first input holds four copies of the first step.
        let x = il.last_input().to_vec();
        assert_eq!(x.len(), 48);
        assert!(x[..28].iter().all(|&d| d == 2.0));
        assert_eq!(&x[28..36], &[0.2, 0.0, 0.2, 0.0, 0.2, 0.0, 0.2, 0.0]);
        // Lanes of the wrong count stop the robot and say why.
        let short = lanes(6, 2.0);
        let c = il.decide(&PolicyInput {
            lanes: &short,
            dt_s: 10.0,
            ..input
        });
        assert_eq!(c, VelocityCommand::STOP);
        assert!(il.last_error().unwrap().contains("lanes"));
    }
}
