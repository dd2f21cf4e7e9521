//! `dpoom train-rl --policy cadrl|sarl`: CrowdNav's training of its value networks (Chen et
//! al. 2019, `crowd_nav/train.py`), in CrowdNav's environment ([`CrowdEnv`]).
//!
//! 1. **Imitation**: an ORCA robot (radius + 0.01 + `safety_space` 0.15 m) drives
//!    `il_episodes` (3,000) circle-crossing cases; every state of an episode that ended in
//!    success or collision is stored with its discounted return
//!    `sum_t gamma^((t - i) dt v_pref) r_t`, and the network is fitted for `il_epochs` (50)
//!    by SGD with momentum 0.9 (lr 0.01), batches of 100, MSE.
//! 2. **Reinforcement**: `rl_episodes` (10,000) episodes of the value policy, epsilon-greedy
//!    (0.5 -> 0.1 linearly over 4,000 episodes). States of successful or colliding episodes go
//!    into the replay memory (100,000) with the target `r_i + gamma^(dt v_pref) V'(s_{i+1})`
//!    (just `r_i` at the end), where `V'` is a target network refreshed every 50 episodes.
//!    After every episode, 100 batches of 100 are trained (SGD momentum, lr 0.001).
//!
//! Training cases are drawn with CrowdNav's circle-crossing rules from numpy seeds
//! `1000 + 100000 + k`, validation cases from `1000 + 50000 + k`; the benchmark's test cases
//! are `1000 + i` for i < 500, so none is ever trained on. Every `eval_every` episodes the
//! greedy policy runs `eval_episodes` validation cases. `--curves DIR` writes the training
//! curve (per episode: phase, epsilon, outcome, loss) and the validation rows as CSV, and an
//! SVG of the rolling success and collision rates and the loss.
//!
//! Departures from CrowdNav: the lookahead propagates humans at constant velocity (see
//! [`crate::nav::policy::value`]); the training robot is holonomic with perfect perception,
//! as CrowdNav's. The schedule's every number is a flag, so a shorter run can be made (and is
//! recorded in the model's metadata).

use std::fmt::Write as _;
use std::io::{IsTerminal, Write as _};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use candle_core::{Device, Tensor, Var};
use clap::Args;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::app::bench_nav::crowdnav::{clamp_speed, generate_case, CrowdEnv, CrowdNavParams, Layout};
use crate::app::episode::Outcome;
use crate::config::Config;
use crate::nav::orca::AgentParams;
use crate::nav::policy::value::net::{Kind, ValueMeta, ValueNet};
use crate::nav::policy::value::{action_velocity, rotate, ValuePolicy, JOINT_DIM};

#[derive(Debug, Clone, Args)]
pub struct TrainRlArgs {
    /// cadrl or sarl.
    #[arg(long)]
    pub policy: String,
    /// Where the model goes (safetensors); default `models/<policy>-crowdnav.safetensors`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue from this model (skips imitation unless `--il-episodes` is given too).
    #[arg(long)]
    pub init: Option<PathBuf>,
    #[arg(long)]
    pub il_episodes: Option<usize>,
    #[arg(long, default_value_t = 50)]
    pub il_epochs: usize,
    #[arg(long, default_value_t = 0.01)]
    pub il_lr: f64,
    /// Added to the ORCA demonstrator's radius, meters.
    #[arg(long, default_value_t = 0.15)]
    pub safety_space: f64,
    #[arg(long, default_value_t = 10_000)]
    pub rl_episodes: usize,
    #[arg(long, default_value_t = 0.001)]
    pub rl_lr: f64,
    /// Training batches after every RL episode.
    #[arg(long, default_value_t = 100)]
    pub train_batches: usize,
    #[arg(long, default_value_t = 100)]
    pub batch: usize,
    #[arg(long, default_value_t = 0.5)]
    pub epsilon_start: f64,
    #[arg(long, default_value_t = 0.1)]
    pub epsilon_end: f64,
    /// Episodes over which epsilon falls linearly.
    #[arg(long, default_value_t = 4000)]
    pub epsilon_decay: usize,
    /// Episodes between target-network refreshes.
    #[arg(long, default_value_t = 50)]
    pub target_update: usize,
    /// Replay memory size (states).
    #[arg(long, default_value_t = 100_000)]
    pub capacity: usize,
    #[arg(long, default_value_t = 0.9)]
    pub gamma: f64,
    /// Episodes between validation runs (0: only at the end).
    #[arg(long, default_value_t = 1000)]
    pub eval_every: usize,
    #[arg(long, default_value_t = 100)]
    pub eval_episodes: usize,
    /// Episodes between checkpoints: the model written over `--out` and the run's state over
    /// `--state` (0: only at the end, or when stopped).
    #[arg(long, default_value_t = 1000)]
    pub checkpoint_every: usize,
    /// Where the run's resumable state goes (network, target network, optimiser, replay memory,
    /// random generator, curves): at every checkpoint and when the run is stopped by Ctrl-C or
    /// SIGTERM. Default: `--out` with the extension `train-state`. Removed when the run ends.
    #[arg(long)]
    pub state: Option<PathBuf>,
    /// Continue a stopped run from its state file, exactly where it stopped. Give the same
    /// schedule flags as the original command (a changed one is refused, named).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Training threads: each batch is split into this many shards trained in parallel and
    /// their gradients summed (data parallelism). candle's own threads inside a matrix product
    /// stay at one: on these small matrices two of those took 62 s where one took 48 s. Part
    /// of the schedule (the sums' rounding depends on the split).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Folder for the training curves (CSV + SVG).
    #[arg(long)]
    pub curves: Option<PathBuf>,
}

impl TrainRlArgs {
    /// The arguments of `dpoom train-rl --policy POLICY` with every other flag at its default
    /// (CrowdNav's schedule), for code that runs training without a command line.
    pub fn defaults(policy: &str) -> Self {
        #[derive(clap::Parser)]
        struct Line {
            #[command(flatten)]
            args: TrainRlArgs,
        }
        <Line as clap::Parser>::parse_from(["train-rl", "--policy", policy]).args
    }
}

/// First numpy case index of the training cases (seed `1000 + index`).
pub const TRAIN_CASE_BASE: u64 = 100_000;
/// First numpy case index of the validation cases.
pub const VAL_CASE_BASE: u64 = 50_000;
/// CrowdNav's default number of imitation episodes.
pub const IL_EPISODES: usize = 3000;

pub mod state;

/// The replay memory: rotated joint states `[humans x 13]` and value targets.
#[derive(Debug, Clone)]
pub struct Memory {
    humans: usize,
    capacity: usize,
    states: Vec<Vec<f32>>,
    values: Vec<f32>,
    next: usize,
}

impl Memory {
    pub fn new(humans: usize, capacity: usize) -> Self {
        Self {
            humans,
            capacity: capacity.max(1),
            states: Vec::new(),
            values: Vec::new(),
            next: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.states.len()
    }

    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// Adds one state; the oldest is overwritten once full.
    pub fn push(&mut self, state: Vec<f32>, value: f32) {
        debug_assert_eq!(state.len(), self.humans * JOINT_DIM);
        if self.states.len() < self.capacity {
            self.states.push(state);
            self.values.push(value);
        } else {
            self.states[self.next] = state;
            self.values[self.next] = value;
        }
        self.next = (self.next + 1) % self.capacity;
    }

    fn batch(&self, idx: &[usize]) -> candle_core::Result<(Tensor, Tensor)> {
        let mut x = Vec::with_capacity(idx.len() * self.humans * JOINT_DIM);
        let mut y = Vec::with_capacity(idx.len());
        for &i in idx {
            x.extend_from_slice(&self.states[i]);
            y.push(self.values[i]);
        }
        Ok((
            Tensor::from_vec(x, (idx.len(), self.humans, JOINT_DIM), &Device::Cpu)?,
            Tensor::from_vec(y, idx.len(), &Device::Cpu)?,
        ))
    }
}

/// SGD with momentum (PyTorch's form: `v = mu v + g`, `p -= lr v`), as CrowdNav trains.
pub struct MomentumSgd {
    vars: Vec<Var>,
    velocity: Vec<Option<Tensor>>,
    pub lr: f64,
    momentum: f64,
    /// Each batch is split into this many shards whose gradients are computed on their own
    /// threads and summed (1: the whole batch on this thread).
    shards: usize,
}

impl MomentumSgd {
    pub fn new(vars: Vec<Var>, lr: f64, momentum: f64) -> Self {
        let n = vars.len();
        Self {
            vars,
            velocity: vec![None; n],
            lr,
            momentum,
            shards: 1,
        }
    }

    /// Splits every batch into `shards` parts trained on as many threads (data parallelism:
    /// the gradient of the batch's mean squared error is the size-weighted sum of the parts').
    /// The sums are taken in a fixed order, so a run is reproducible for a given count; it
    /// differs from another count's in the last bits.
    pub fn with_shards(mut self, shards: usize) -> Self {
        self.shards = shards.max(1);
        self
    }

    /// The momentum buffers, one per parameter (`None` before its first step).
    pub fn velocities(&self) -> &[Option<Tensor>] {
        &self.velocity
    }

    /// Restores momentum buffers saved by [`MomentumSgd::velocities`]; shapes are checked.
    pub fn set_velocities(&mut self, velocity: Vec<Option<Tensor>>) -> anyhow::Result<()> {
        if velocity.len() != self.vars.len() {
            bail!("{} momentum buffers for {} parameters", velocity.len(), self.vars.len());
        }
        for (k, (v, var)) in velocity.iter().zip(&self.vars).enumerate() {
            if let Some(v) = v {
                if v.dims() != var.dims() {
                    bail!(
                        "momentum buffer {k}: shape {:?}, its parameter has {:?}",
                        v.dims(),
                        var.dims()
                    );
                }
            }
        }
        self.velocity = velocity;
        Ok(())
    }

    /// The MSE of `net` over `(x, y)` and its gradient per parameter (`None`: no gradient
    /// reaches it), over `shards` parts of the batch on their own threads.
    fn loss_and_gradients(
        &self,
        net: &ValueNet,
        x: &Tensor,
        y: &Tensor,
    ) -> candle_core::Result<(Tensor, Vec<Option<Tensor>>)> {
        let n = x.dim(0)?;
        let shards = self.shards.min(n).max(1);
        if shards == 1 {
            let loss = (net.forward(x)? - y)?.sqr()?.mean_all()?;
            let grads = loss.backward()?;
            let g = self.vars.iter().map(|v| grads.get(v.as_tensor()).cloned()).collect();
            return Ok((loss, g));
        }
        // Shard k holds rows [k n / shards, (k + 1) n / shards); each returns its sum of
        // squared errors and that sum's gradients, all divided by n at the end.
        let parts: Vec<candle_core::Result<(Tensor, Vec<Option<Tensor>>)>> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..shards)
                .map(|k| {
                    let (lo, hi) = (k * n / shards, (k + 1) * n / shards);
                    scope.spawn(move || -> candle_core::Result<(Tensor, Vec<Option<Tensor>>)> {
                        let (xs, ys) = (x.narrow(0, lo, hi - lo)?, y.narrow(0, lo, hi - lo)?);
                        let sse = (net.forward(&xs)? - ys)?.sqr()?.sum_all()?;
                        let grads = sse.backward()?;
                        let g = self.vars.iter().map(|v| grads.get(v.as_tensor()).cloned()).collect();
                        Ok((sse, g))
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err(candle_core::Error::Msg("a training shard's thread panicked".into())))
                })
                .collect()
        });
        let scale = 1.0 / n as f64;
        let mut loss: Option<Tensor> = None;
        let mut grads: Vec<Option<Tensor>> = vec![None; self.vars.len()];
        for part in parts {
            let (sse, g) = part?;
            loss = Some(match loss {
                Some(l) => (l + sse)?,
                None => sse,
            });
            for (acc, gk) in grads.iter_mut().zip(g) {
                if let Some(gk) = gk {
                    *acc = Some(match acc.take() {
                        Some(a) => (a + gk)?,
                        None => gk,
                    });
                }
            }
        }
        let loss = loss.ok_or_else(|| candle_core::Error::Msg("no training shard".into()))?;
        let grads = grads
            .into_iter()
            .map(|g| g.map(|g| g * scale).transpose())
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(((loss * scale)?, grads))
    }

    /// One step on the MSE of `net` over `(x, y)`; returns the loss.
    pub fn step(&mut self, net: &ValueNet, x: &Tensor, y: &Tensor) -> candle_core::Result<f32> {
        let (loss, grads) = self.loss_and_gradients(net, x, y)?;
        for ((var, vel), g) in self.vars.iter().zip(self.velocity.iter_mut()).zip(&grads) {
            let Some(g) = g else {
                continue;
            };
            let v = match vel.take() {
                Some(prev) => ((prev * self.momentum)? + g)?,
                None => g.clone(),
            };
            var.set(&(var.as_tensor() - (&v * self.lr)?)?)?;
            *vel = Some(v);
        }
        loss.to_scalar::<f32>()
    }
}

/// Who drives a training episode.
enum Driver<'a> {
    /// The ORCA demonstrator with its safety space.
    Orca(AgentParams),
    /// The value policy, epsilon-greedy.
    Value {
        policy: &'a ValuePolicy,
        epsilon: f64,
        rng: &'a mut ChaCha8Rng,
    },
}

/// One episode: the rotated joint state before each step, the rewards, the outcome.
pub struct Rollout {
    pub states: Vec<Vec<f32>>,
    pub rewards: Vec<f64>,
    pub outcome: Outcome,
    pub time_s: f64,
}

fn joint_state(env: &CrowdEnv<'_>) -> Vec<f32> {
    let me = env.self_state();
    env.human_states().iter().flat_map(|h| rotate(&me, h, true)).collect()
}

fn rollout(p: &CrowdNavParams, case: u64, driver: &mut Driver<'_>, scratch: &mut Vec<f32>) -> anyhow::Result<Rollout> {
    let humans = generate_case(Layout::Circle, case, p)?;
    let mut env = CrowdEnv::new(p, &humans, false);
    let mut states = Vec::new();
    let mut rewards = Vec::new();
    loop {
        states.push(joint_state(&env));
        let me = env.self_state();
        let v = match driver {
            Driver::Orca(agent) => clamp_speed(
                env.orca_robot_velocity(agent, &env.human_obstacles(p.orca_radius_pad_m)),
                p.robot_v_pref_mps,
            ),
            Driver::Value { policy, epsilon, rng } => {
                let action = if rng.random::<f64>() < *epsilon {
                    policy.space.actions[rng.random_range(0..policy.space.len())]
                } else {
                    policy.choose(&me, &env.human_states(), scratch)?.action
                };
                action_velocity(action, me.theta_rad)
            }
        };
        let step = env.step(v, 0.0);
        rewards.push(step.reward);
        if let Some(outcome) = step.outcome {
            return Ok(Rollout {
                states,
                rewards,
                outcome,
                time_s: env.time_s(),
            });
        }
    }
}

/// The discounted returns of an imitation episode (CrowdNav's `update_memory` for IL).
pub fn discounted_returns(rewards: &[f64], gamma_bar: f64) -> Vec<f64> {
    let mut out = vec![0.0; rewards.len()];
    let mut acc = 0.0;
    for i in (0..rewards.len()).rev() {
        acc = rewards[i] + gamma_bar * acc;
        out[i] = acc;
    }
    out
}

/// RL targets: `r_i + gamma_bar V'(s_{i+1})`, the last state just its reward.
fn td_targets(r: &Rollout, target: &ValueNet, humans: usize, gamma_bar: f64) -> anyhow::Result<Vec<f64>> {
    let n = r.states.len();
    let next_values = if n > 1 {
        let flat: Vec<f32> = r.states[1..].iter().flatten().copied().collect();
        target.values(&flat, n - 1, humans)?
    } else {
        Vec::new()
    };
    Ok((0..n)
        .map(|i| {
            if i + 1 == n {
                r.rewards[i]
            } else {
                r.rewards[i] + gamma_bar * next_values[i] as f64
            }
        })
        .collect())
}

/// Which stage a curve row belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Phase {
    Il,
    Rl,
}

impl std::fmt::Display for Phase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Phase::Il => "il",
            Phase::Rl => "rl",
        })
    }
}

/// One row of the training curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurveRow {
    pub phase: Phase,
    pub episode: usize,
    pub epsilon: f64,
    pub outcome: Outcome,
    pub time_s: f64,
    /// Mean training loss after this episode (RL), or of the epoch (IL rows, `episode` = epoch).
    pub loss: f64,
}

/// One validation run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalRow {
    pub episode: usize,
    pub success_rate: f64,
    pub collision_rate: f64,
    pub timeout_rate: f64,
    pub mean_time_s: Option<f64>,
}

fn evaluate(policy: &ValuePolicy, p: &CrowdNavParams, episodes: usize, at: usize) -> anyhow::Result<EvalRow> {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut scratch = Vec::new();
    let mut counts = [0usize; 3];
    let mut times = Vec::new();
    for k in 0..episodes {
        let mut driver = Driver::Value {
            policy,
            epsilon: 0.0,
            rng: &mut rng,
        };
        let r = rollout(p, VAL_CASE_BASE + k as u64, &mut driver, &mut scratch)?;
        match r.outcome {
            Outcome::Success => {
                counts[0] += 1;
                times.push(r.time_s);
            }
            Outcome::Collision => counts[1] += 1,
            Outcome::Timeout | Outcome::Finished => counts[2] += 1,
        }
    }
    let n = episodes.max(1) as f64;
    Ok(EvalRow {
        episode: at,
        success_rate: counts[0] as f64 / n,
        collision_rate: counts[1] as f64 / n,
        timeout_rate: counts[2] as f64 / n,
        mean_time_s: (!times.is_empty()).then(|| times.iter().sum::<f64>() / times.len() as f64),
    })
}

/// Everything a run produced.
pub struct RlReport {
    pub net: ValueNet,
    pub curve: Vec<CurveRow>,
    pub evals: Vec<EvalRow>,
    /// `Some(episodes done)` when the run was stopped before the end of its schedule (its state
    /// was written to continue from); `None` when it ran to the end.
    pub stopped_at: Option<usize>,
    /// Wall time of the whole run, every resumed part included, seconds.
    pub wall_s: f64,
}

impl RlReport {
    fn of(run: RlRun, wall_s: f64, stopped_at: Option<usize>) -> Self {
        Self {
            wall_s,
            net: run.net,
            curve: run.curve,
            evals: run.evals,
            stopped_at,
        }
    }
}

/// How a run is steered from outside: where its resumable state goes and when to stop early.
#[derive(Default)]
pub struct Control<'a> {
    /// Written at every checkpoint and when stopped (see [`state`]); `None`: not written.
    pub state_path: Option<&'a Path>,
    /// Set (by a signal) to stop after the current RL episode, with the state written.
    pub stop: Option<&'a std::sync::atomic::AtomicBool>,
}

fn check_args(a: &TrainRlArgs) -> anyhow::Result<()> {
    let prob = |name: &str, v: f64| {
        if !(0.0..=1.0).contains(&v) {
            bail!("--{name} {v} must be within [0, 1]");
        }
        Ok(())
    };
    prob("epsilon-start", a.epsilon_start)?;
    prob("epsilon-end", a.epsilon_end)?;
    if !(a.gamma > 0.0 && a.gamma <= 1.0) {
        bail!("--gamma {} must be in (0, 1]", a.gamma);
    }
    for (name, v) in [("il-lr", a.il_lr), ("rl-lr", a.rl_lr)] {
        if !(v.is_finite() && v > 0.0) {
            bail!("--{name} {v} must be a positive number");
        }
    }
    if !(a.safety_space.is_finite() && (0.0..=1.0).contains(&a.safety_space)) {
        bail!("--safety-space {} must be within [0, 1] m", a.safety_space);
    }
    if a.batch == 0 || a.capacity == 0 {
        bail!("--batch and --capacity must be at least 1");
    }
    if a.threads == 0 {
        bail!("--threads must be at least 1");
    }
    Ok(())
}

/// Shuffled minibatches of `memory`, in place of a PyTorch `DataLoader(shuffle=True)`.
fn epoch_batches(n: usize, batch: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<usize>> {
    let mut idx: Vec<usize> = (0..n).collect();
    rand::seq::SliceRandom::shuffle(idx.as_mut_slice(), rng);
    idx.chunks(batch).map(<[usize]>::to_vec).collect()
}

/// A run between RL episodes: everything the rest of the schedule depends on. [`state`]
/// writes and reads it, so a stopped run continues exactly as if it had not stopped.
pub(crate) struct RlRun {
    pub(crate) schedule: state::Schedule,
    pub(crate) net: ValueNet,
    /// The target network `V'` of the TD targets.
    pub(crate) target: ValueNet,
    pub(crate) opt: MomentumSgd,
    pub(crate) memory: Memory,
    pub(crate) rng: ChaCha8Rng,
    /// The next training case's index.
    pub(crate) case: u64,
    pub(crate) episodes_done: usize,
    pub(crate) curve: Vec<CurveRow>,
    pub(crate) evals: Vec<EvalRow>,
    /// Wall time of the parts of the run before this process, seconds.
    pub(crate) wall_before_s: f64,
}

/// Runs the whole schedule, or the rest of it from `resume`. `progress` gets a line per
/// episode or epoch.
pub fn train(
    args: &TrainRlArgs,
    start: Option<ValueNet>,
    resume: Option<PathBuf>,
    control: Control<'_>,
    progress: &mut dyn FnMut(&str),
) -> anyhow::Result<RlReport> {
    check_args(args)?;
    let began = Instant::now();
    let p = CrowdNavParams::default();
    let schedule = state::Schedule::of(args, start.is_some())?;
    let mut run = match resume {
        Some(path) => {
            let run = state::load(&path, &schedule)?;
            progress(&format!(
                "resumed {} at RL episode {}/{} ({} states in memory, {:.0} s of training before)",
                path.display(),
                run.episodes_done,
                schedule.rl_episodes,
                run.memory.len(),
                run.wall_before_s
            ));
            run
        }
        None => {
            let run = imitation(&schedule, start, &p, args.eval_episodes, progress)?;
            // Imitation is minutes to an hour of work: a stop before the first RL checkpoint
            // resumes from its end.
            if let (Some(path), true) = (control.state_path, args.rl_episodes > 0) {
                state::save(&run, run.wall_before_s + began.elapsed().as_secs_f64(), path)?;
            }
            run
        }
    };
    let humans = p.human_num;
    let gamma_bar = args.gamma.powf(p.time_step_s * p.robot_v_pref_mps);
    let mut scratch = Vec::new();
    let wall = |run: &RlRun| run.wall_before_s + began.elapsed().as_secs_f64();

    // 2. Reinforcement learning.
    let policy = ValuePolicy::new(run.net.clone(), p.robot_v_pref_mps);
    while run.episodes_done < args.rl_episodes {
        let episode = run.episodes_done + 1;
        let frac = ((episode - 1) as f64 / args.epsilon_decay.max(1) as f64).min(1.0);
        let epsilon = args.epsilon_start + (args.epsilon_end - args.epsilon_start) * frac;
        let r = rollout(
            &p,
            run.case,
            &mut Driver::Value {
                policy: &policy,
                epsilon,
                rng: &mut run.rng,
            },
            &mut scratch,
        )?;
        run.case += 1;
        if matches!(r.outcome, Outcome::Success | Outcome::Collision) {
            let targets = td_targets(&r, &run.target, humans, gamma_bar)?;
            for (s, v) in r.states.iter().zip(targets) {
                run.memory.push(s.clone(), v as f32);
            }
        }
        let mut sum = 0.0;
        let mut done = 0;
        if run.memory.len() >= args.batch {
            for _ in 0..args.train_batches {
                let idx: Vec<usize> = (0..args.batch)
                    .map(|_| run.rng.random_range(0..run.memory.len()))
                    .collect();
                let (x, y) = run.memory.batch(&idx)?;
                sum += run.opt.step(&run.net, &x, &y)? as f64;
                done += 1;
            }
        }
        let loss = if done > 0 { sum / done as f64 } else { f64::NAN };
        run.curve.push(CurveRow {
            phase: Phase::Rl,
            episode,
            epsilon,
            outcome: r.outcome,
            time_s: r.time_s,
            loss,
        });
        if episode % args.target_update.max(1) == 0 {
            run.target.load_from(&run.net)?;
        }
        run.episodes_done = episode;
        let (success, collision) = recent_rl_rates(&run.curve, 100);
        progress(&format!(
            "rl: episode {episode}/{} eps {epsilon:.2} last-100 success {success:.2} collision {collision:.2} loss {loss:.5}",
            args.rl_episodes,
        ));
        if args.eval_every > 0 && episode % args.eval_every == 0 && episode < args.rl_episodes {
            let e = evaluate(&policy, &p, args.eval_episodes, episode)?;
            progress(&format!(
                "validation at {episode}: success {:.2} collision {:.2} timeout {:.2}",
                e.success_rate, e.collision_rate, e.timeout_rate
            ));
            run.evals.push(e);
        }
        let stop = control
            .stop
            .is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed));
        let checkpoint = args.checkpoint_every > 0 && episode % args.checkpoint_every == 0;
        if checkpoint || (stop && episode < args.rl_episodes) {
            if let Some(out) = &args.out {
                save_value_model(&run.net, out)?;
            }
            if let Some(path) = control.state_path {
                state::save(&run, wall(&run), path)?;
            }
        }
        if stop && episode < args.rl_episodes {
            let wall_s = wall(&run);
            return Ok(RlReport::of(run, wall_s, Some(episode)));
        }
    }
    if args.rl_episodes > 0 {
        run.evals
            .push(evaluate(&policy, &p, args.eval_episodes, args.rl_episodes)?);
    }
    let wall_s = wall(&run);
    Ok(RlReport::of(run, wall_s, None))
}

/// Success and collision rates over the last `n` RL episodes of `curve` (0 before the first).
fn recent_rl_rates(curve: &[CurveRow], n: usize) -> (f64, f64) {
    let last: Vec<Outcome> = curve
        .iter()
        .rev()
        .filter(|r| r.phase == Phase::Rl)
        .take(n)
        .map(|r| r.outcome)
        .collect();
    let rate = |o: Outcome| last.iter().filter(|x| **x == o).count() as f64 / last.len().max(1) as f64;
    (rate(Outcome::Success), rate(Outcome::Collision))
}

/// 1. Imitation of ORCA: the start of a run, up to its first RL episode.
fn imitation(
    schedule: &state::Schedule,
    start: Option<ValueNet>,
    p: &CrowdNavParams,
    eval_episodes: usize,
    progress: &mut dyn FnMut(&str),
) -> anyhow::Result<RlRun> {
    let kind = Kind::parse(&schedule.policy)?;
    let source = schedule.source();
    let mut net = match start {
        Some(n) => {
            if n.meta().kind != kind {
                bail!("--init holds a {} network, not {}", n.meta().kind.name(), kind.name());
            }
            n
        }
        None => ValueNet::init(
            ValueMeta {
                v_pref_mps: p.robot_v_pref_mps,
                ..ValueMeta::crowdnav(kind, &source)
            },
            schedule.seed,
        )?,
    };
    net.meta_mut().source = source;
    let gamma_bar = schedule.gamma.powf(p.time_step_s * p.robot_v_pref_mps);
    let mut rng = ChaCha8Rng::seed_from_u64(schedule.seed);
    let mut memory = Memory::new(p.human_num, schedule.capacity);
    let mut curve = Vec::new();
    let mut evals = Vec::new();
    let mut scratch = Vec::new();
    let mut case = TRAIN_CASE_BASE;
    let il_episodes = schedule.il_episodes;
    if il_episodes > 0 {
        let demo = p.orca_agent(p.robot_radius_m + schedule.safety_space, p.robot_v_pref_mps);
        let mut kept = 0;
        for k in 0..il_episodes {
            let r = rollout(p, case, &mut Driver::Orca(demo), &mut scratch)?;
            case += 1;
            if matches!(r.outcome, Outcome::Success | Outcome::Collision) {
                kept += 1;
                for (s, v) in r.states.into_iter().zip(discounted_returns(&r.rewards, gamma_bar)) {
                    memory.push(s, v as f32);
                }
            }
            if (k + 1) % 500 == 0 || k + 1 == il_episodes {
                progress(&format!(
                    "imitation: {}/{il_episodes} ORCA episodes ({kept} kept, {} states)",
                    k + 1,
                    memory.len()
                ));
            }
        }
        if memory.is_empty() {
            bail!("the ORCA demonstrator produced no usable episode");
        }
        let mut opt = MomentumSgd::new(net.vars(), schedule.il_lr, 0.9).with_shards(schedule.threads);
        for epoch in 1..=schedule.il_epochs {
            let mut sum = 0.0;
            let batches = epoch_batches(memory.len(), schedule.batch, &mut rng);
            for b in &batches {
                let (x, y) = memory.batch(b)?;
                sum += opt.step(&net, &x, &y)? as f64;
            }
            let loss = sum / batches.len().max(1) as f64;
            curve.push(CurveRow {
                phase: Phase::Il,
                episode: epoch,
                epsilon: 0.0,
                outcome: Outcome::Success,
                time_s: 0.0,
                loss,
            });
            progress(&format!(
                "imitation: epoch {epoch}/{} loss {loss:.5}",
                schedule.il_epochs
            ));
        }
        let policy = ValuePolicy::new(net.clone(), p.robot_v_pref_mps);
        let e = evaluate(&policy, p, eval_episodes, 0)?;
        progress(&format!(
            "validation after imitation: success {:.2} collision {:.2} timeout {:.2}",
            e.success_rate, e.collision_rate, e.timeout_rate
        ));
        evals.push(e);
    }
    Ok(RlRun {
        target: net.deep_copy()?,
        opt: MomentumSgd::new(net.vars(), schedule.rl_lr, 0.9).with_shards(schedule.threads),
        net,
        memory,
        rng,
        case,
        episodes_done: 0,
        curve,
        evals,
        wall_before_s: 0.0,
        schedule: schedule.clone(),
    })
}

/// The training curve as CSV.
pub fn curve_csv(rows: &[CurveRow]) -> String {
    let mut s = String::from("phase,episode,epsilon,outcome,time_s,loss\n");
    for r in rows {
        let _ = writeln!(
            s,
            "{},{},{:.4},{:?},{:.2},{:.6}",
            r.phase, r.episode, r.epsilon, r.outcome, r.time_s, r.loss
        );
    }
    s
}

/// The validation runs as CSV.
pub fn evals_csv(rows: &[EvalRow]) -> String {
    let mut s = String::from("episode,success_rate,collision_rate,timeout_rate,mean_time_s\n");
    for r in rows {
        let _ = writeln!(
            s,
            "{},{:.3},{:.3},{:.3},{}",
            r.episode,
            r.success_rate,
            r.collision_rate,
            r.timeout_rate,
            r.mean_time_s.map(|t| format!("{t:.2}")).unwrap_or_default()
        );
    }
    s
}

/// An SVG of the RL phase: the success and collision rates over the last 100 episodes (green,
/// red; 0..1) and the loss (black, scaled to its maximum), per episode.
pub fn curve_svg(kind: &str, rows: &[CurveRow]) -> String {
    let rl: Vec<&CurveRow> = rows.iter().filter(|r| r.phase == Phase::Rl).collect();
    let n = rl.len().max(2);
    let (w, h, pad) = (640.0, 320.0, 40.0);
    let x = |i: usize| pad + (w - 2.0 * pad) * i as f64 / (n - 1) as f64;
    let y = |v: f64| h - pad - (h - 2.0 * pad) * v.clamp(0.0, 1.0);
    let top = rl.iter().map(|r| r.loss).filter(|v| v.is_finite()).fold(1e-9, f64::max);
    let rolling = |o: Outcome| -> String {
        let mut pts = Vec::new();
        let mut window = std::collections::VecDeque::new();
        for (i, r) in rl.iter().enumerate() {
            window.push_back(r.outcome == o);
            if window.len() > 100 {
                window.pop_front();
            }
            let rate = window.iter().filter(|b| **b).count() as f64 / window.len() as f64;
            pts.push(format!("{:.1},{:.1}", x(i), y(rate)));
        }
        pts.join(" ")
    };
    let loss: Vec<String> = rl
        .iter()
        .enumerate()
        .filter(|(_, r)| r.loss.is_finite())
        .map(|(i, r)| format!("{:.1},{:.1}", x(i), y(r.loss / top)))
        .collect();
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"11\">\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\
         <text x=\"{pad}\" y=\"20\">{kind} RL: last-100 success (green), collision (red), loss (black, max {top:.4}); {} episodes</text>\
         <polyline fill=\"none\" stroke=\"green\" points=\"{}\"/><polyline fill=\"none\" stroke=\"red\" points=\"{}\"/>\
         <polyline fill=\"none\" stroke=\"black\" stroke-width=\"0.5\" points=\"{}\"/></svg>\n",
        rl.len(),
        rolling(Outcome::Success),
        rolling(Outcome::Collision),
        loss.join(" ")
    )
}

/// Writes a value model atomically (a `.part` file renamed into place).
pub fn save_value_model(net: &ValueNet, path: &Path) -> anyhow::Result<()> {
    super::write_atomically(path, &net.to_bytes()?)
}

/// Loads a value model.
pub fn load_value_model(path: &Path) -> anyhow::Result<ValueNet> {
    let bytes = std::fs::read(path).with_context(|| format!("reading the model {}", path.display()))?;
    Ok(ValueNet::from_bytes(&bytes, &path.display().to_string())?)
}

/// The default state file of a run writing `out`: beside it, extension `train-state`.
pub fn default_state_path(out: &Path) -> PathBuf {
    out.with_extension("train-state")
}

/// Keeps glibc from returning every large buffer to the kernel. candle allocates a fresh
/// buffer per operation; above 128 KiB glibc maps and unmaps each one, and the page faults and
/// zeroing took 7 of 48 s of a short SARL run (sys time 7.2 -> 0.0 s, wall 48 -> 42 s with
/// these thresholds). Training holds only a few tens of MB, so keeping them mapped is cheap.
fn keep_large_allocations() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator tuning parameters; it is called before this command
    // starts any thread of its own, and glibc serialises it against allocation anyway.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 256 << 20);
    }
}

pub fn run(args: &TrainRlArgs, _cfg: &Config) -> anyhow::Result<()> {
    let kind = Kind::parse(&args.policy)?;
    check_args(args)?;
    // candle's own threads are at one (`cli::main`); the parallelism is the shards'.
    keep_large_allocations();
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| crate::app::bench_nav::default_value_model(kind));
    let state_path = args.state.clone().unwrap_or_else(|| default_state_path(&out));
    let start = args.init.as_deref().map(load_value_model).transpose()?;
    let args = TrainRlArgs {
        out: Some(out.clone()),
        ..args.clone()
    };
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    {
        // The run writes its state after the current episode; a second signal quits at once.
        let stop = stop.clone();
        crate::app::signals::on_stop_signal(
            "train-rl-signals",
            Some("stopping after this episode (the state is written to resume from); again to quit now"),
            move || stop.store(true, std::sync::atomic::Ordering::Relaxed),
        )?;
    }
    let tty = std::io::stderr().is_terminal();
    let wall = Instant::now();
    let mut last_print = Instant::now();
    let mut progress = |line: &str| {
        if tty {
            eprint!("\r[{:>6.0} s] {line}\x1b[K", wall.elapsed().as_secs_f64());
            let _ = std::io::stderr().flush();
        } else if last_print.elapsed().as_secs_f64() >= 10.0 || !line.starts_with("rl: episode") {
            eprintln!("[{:>6.0} s] {line}", wall.elapsed().as_secs_f64());
            last_print = Instant::now();
        }
    };
    let control = Control {
        state_path: Some(&state_path),
        stop: Some(&stop),
    };
    let report = train(&args, start, args.resume.clone(), control, &mut progress)?;
    if tty {
        eprintln!();
    }
    save_value_model(&report.net, &out)?;
    if let Some(dir) = &args.curves {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        std::fs::write(dir.join("curve.csv"), curve_csv(&report.curve))?;
        std::fs::write(dir.join("validation.csv"), evals_csv(&report.evals))?;
        std::fs::write(dir.join("curve.svg"), curve_svg(kind.name(), &report.curve))?;
    }
    if let Some(done) = report.stopped_at {
        bail!(
            "stopped after RL episode {done} of {}: the state is in {} and the model so far in {}; continue with the \
             same command and --resume {}",
            args.rl_episodes,
            state_path.display(),
            out.display(),
            state_path.display()
        );
    }
    if state_path.exists() {
        std::fs::remove_file(&state_path)
            .with_context(|| format!("removing the finished run's {}", state_path.display()))?;
    }
    println!(
        "model: {} ({:.0} s in this process, {:.0} s in all)",
        out.display(),
        wall.elapsed().as_secs_f64(),
        report.wall_s
    );
    print!("{}", evals_csv(&report.evals));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::policy::value::{HumanState, SelfState};

    #[test]
    fn the_progress_rates_are_over_the_last_rl_episodes_only() {
        let row = |phase: Phase, outcome: Outcome| CurveRow {
            phase,
            episode: 1,
            epsilon: 0.1,
            outcome,
            time_s: 1.0,
            loss: 0.0,
        };
        let mut curve = vec![row(Phase::Il, Outcome::Collision); 5];
        assert_eq!(recent_rl_rates(&curve, 100), (0.0, 0.0));
        curve.extend([
            row(Phase::Rl, Outcome::Collision),
            row(Phase::Rl, Outcome::Success),
            row(Phase::Rl, Outcome::Timeout),
            row(Phase::Rl, Outcome::Success),
        ]);
        // Imitation rows never count, and only the last `n` RL episodes do.
        assert_eq!(recent_rl_rates(&curve, 100), (0.5, 0.25));
        assert_eq!(recent_rl_rates(&curve, 3), (2.0 / 3.0, 0.0));
    }

    fn meta(kind: Kind) -> ValueMeta {
        ValueMeta::crowdnav(kind, "test")
    }

    /// Crowds whose value is a known function of the goal distance and the nearest human.
    fn synthetic(n: usize, seed: u64) -> Memory {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut m = Memory::new(3, n);
        for _ in 0..n {
            let s = SelfState {
                px: 0.0,
                py: rng.random_range(-4.0..4.0),
                vx: 0.0,
                vy: rng.random_range(0.0..1.0),
                radius_m: 0.3,
                gx: 0.0,
                gy: 4.0,
                v_pref_mps: 1.0,
                theta_rad: 0.0,
            };
            let hs: Vec<HumanState> = (0..3)
                .map(|_| HumanState {
                    px: rng.random_range(-4.0..4.0),
                    py: rng.random_range(-4.0..4.0),
                    vx: rng.random_range(-1.0..1.0),
                    vy: rng.random_range(-1.0..1.0),
                    radius_m: 0.3,
                })
                .collect();
            let dg = 4.0 - s.py;
            let near = hs
                .iter()
                .map(|h| (h.px - s.px).hypot(h.py - s.py))
                .fold(f64::INFINITY, f64::min);
            let value = 0.9f64.powf(dg) - if near < 1.0 { 0.3 } else { 0.0 };
            m.push(hs.iter().flat_map(|h| rotate(&s, h, true)).collect(), value as f32);
        }
        m
    }

    /// Both networks learn a value that depends on the goal and on the crowd: the loss falls
    /// well below the targets' variance (which a network without gradients would stay at).
    #[test]
    fn both_networks_fit_a_known_value_function() {
        for kind in [Kind::Cadrl, Kind::Sarl] {
            let net = ValueNet::init(meta(kind), 1).unwrap();
            let train = synthetic(2000, 1);
            let mean = train.values.iter().sum::<f32>() / train.len() as f32;
            let var = train.values.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / train.len() as f32;
            let mut opt = MomentumSgd::new(net.vars(), 0.01, 0.9);
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            let mut last = f32::NAN;
            for _ in 0..15 {
                let mut sum = 0.0;
                let batches = epoch_batches(train.len(), 100, &mut rng);
                for b in &batches {
                    let (x, y) = train.batch(b).unwrap();
                    sum += opt.step(&net, &x, &y).unwrap();
                }
                last = sum / batches.len() as f32;
            }
            assert!(last < 0.35 * var, "{kind:?}: loss {last} against a variance of {var}");
        }
    }

    /// A schedule small enough for a test: a few ORCA episodes, then RL episodes of two
    /// batches each, the target network refreshed every other episode.
    fn tiny(policy: &str) -> TrainRlArgs {
        TrainRlArgs {
            il_episodes: Some(3),
            il_epochs: 1,
            rl_episodes: 5,
            train_batches: 2,
            batch: 8,
            epsilon_decay: 3,
            target_update: 2,
            capacity: 150,
            eval_every: 0,
            eval_episodes: 1,
            checkpoint_every: 0,
            seed: 7,
            ..TrainRlArgs::defaults(policy)
        }
    }

    fn flat_params(net: &ValueNet) -> Vec<(String, Vec<f32>)> {
        let mut t: Vec<(String, Vec<f32>)> = net
            .tensors()
            .into_iter()
            .map(|(n, t)| (n, t.flatten_all().unwrap().to_vec1::<f32>().unwrap()))
            .collect();
        t.sort_by(|a, b| a.0.cmp(&b.0));
        t
    }

    /// Runs `args` with its state written to a temporary file and a stop requested once
    /// `stop_after` RL episodes are done (0: from the start, so after the first).
    fn stopped_run(args: &TrainRlArgs, stop_after: usize) -> (tempfile::TempDir, PathBuf, RlReport) {
        let dir = tempfile::tempdir().unwrap();
        let state_path = dir.path().join("run.train-state");
        let stop = std::sync::atomic::AtomicBool::new(stop_after == 0);
        let mut progress = |line: &str| {
            if line.starts_with(&format!("rl: episode {stop_after}/")) {
                stop.store(true, std::sync::atomic::Ordering::Relaxed);
            }
        };
        let control = Control {
            state_path: Some(&state_path),
            stop: Some(&stop),
        };
        let report = train(args, None, None, control, &mut progress).unwrap();
        assert!(state_path.exists());
        (dir, state_path, report)
    }

    /// A run stopped after episode 2 and resumed from its state file ends bit for bit where
    /// the same run without the stop ends: weights, curve and validation. The replay memory
    /// wraps (capacity 150) and the target network is refreshed across the stop, so every part
    /// of the state matters.
    #[test]
    fn a_stopped_run_resumes_exactly() {
        // CADRL: the state is the same for both networks, and SARL's lookahead is 5x slower in
        // the test profile. Two threads: the shards' sums are restored like the rest.
        let args = TrainRlArgs {
            threads: 2,
            ..tiny("cadrl")
        };
        let straight = train(&args, None, None, Control::default(), &mut |_| {}).unwrap();
        assert!(straight.stopped_at.is_none());

        let (_dir, state_path, first) = stopped_run(&args, 2);
        assert_eq!(first.stopped_at, Some(2));

        let mut lines = Vec::new();
        let resumed = train(
            &args,
            None,
            Some(state_path.clone()),
            Control::default(),
            &mut |l: &str| lines.push(l.to_string()),
        )
        .unwrap();
        assert!(lines[0].contains("at RL episode 2/5"), "{lines:?}");
        assert!(resumed.stopped_at.is_none());
        assert_eq!(flat_params(&resumed.net), flat_params(&straight.net));
        assert_eq!(curve_csv(&resumed.curve), curve_csv(&straight.curve));
        assert_eq!(resumed.evals, straight.evals);
        assert_eq!(resumed.net.meta(), straight.net.meta());

        // The weights at the stop are not the final ones: the comparison can tell.
        assert_ne!(flat_params(&first.net), flat_params(&straight.net));
    }

    /// The state is written as soon as imitation ends, so a stop before the first RL
    /// checkpoint loses no imitation work.
    #[test]
    fn the_state_is_written_when_imitation_ends() {
        let dir = tempfile::tempdir().unwrap();
        let state_path = dir.path().join("run.train-state");
        let args = TrainRlArgs {
            rl_episodes: 2,
            ..tiny("cadrl")
        };
        let mut seen = false;
        let control = Control {
            state_path: Some(&state_path),
            stop: None,
        };
        train(&args, None, None, control, &mut |line: &str| {
            if line.starts_with("rl: episode 1/") {
                seen = state_path.exists();
            }
        })
        .unwrap();
        assert!(seen, "no state on disk during the first RL episode");
        let run = state::load(&state_path, &state::Schedule::of(&args, false).unwrap()).unwrap();
        assert_eq!(run.episodes_done, 0, "the imitation-end state");
        assert!(!run.memory.is_empty());
    }

    /// A changed schedule, a corrupt file and a file that is not a state are refused with the
    /// flag or the file named.
    #[test]
    fn bad_resumes_are_refused() {
        let args = TrainRlArgs {
            rl_episodes: 3,
            ..tiny("cadrl")
        };
        let (dir, state_path, first) = stopped_run(&args, 0);
        assert_eq!(first.stopped_at, Some(1));
        let resume = |a: &TrainRlArgs, path: &Path| {
            train(a, None, Some(path.to_path_buf()), Control::default(), &mut |_| {})
                .err()
                .map(|e| format!("{e:#}"))
                .unwrap_or_default()
        };
        let e = resume(
            &TrainRlArgs {
                rl_lr: 0.002,
                ..args.clone()
            },
            &state_path,
        );
        assert!(e.contains("--rl-lr is 0.002") && e.contains("0.001"), "{e}");
        let e = resume(
            &TrainRlArgs {
                policy: "sarl".into(),
                ..args.clone()
            },
            &state_path,
        );
        assert!(e.contains("--policy"), "{e}");

        let mut bytes = std::fs::read(&state_path).unwrap();
        bytes.truncate(bytes.len() / 2);
        let cut = dir.path().join("cut.train-state");
        std::fs::write(&cut, &bytes).unwrap();
        let e = resume(&args, &cut);
        assert!(e.contains("cut.train-state"), "{e}");

        let model = dir.path().join("model.safetensors");
        save_value_model(&ValueNet::init(meta(Kind::Cadrl), 1).unwrap(), &model).unwrap();
        let e = resume(&args, &model);
        assert!(
            e.contains("model.safetensors") && e.contains("not a train-rl state"),
            "{e}"
        );
        assert!(resume(&args, &state_path).is_empty(), "the intact state resumes");
    }

    /// The gradient over shards (unequal ones: 100 rows in 3) is the whole batch's, for both
    /// networks; a broken weighting or a lost shard would be off by a third or more.
    #[test]
    fn sharded_gradients_are_the_whole_batchs() {
        for kind in [Kind::Cadrl, Kind::Sarl] {
            let net = ValueNet::init(meta(kind), 5).unwrap();
            let m = synthetic(100, 3);
            let idx: Vec<usize> = (0..100).collect();
            let (x, y) = m.batch(&idx).unwrap();
            let whole = MomentumSgd::new(net.vars(), 0.01, 0.9);
            let split = MomentumSgd::new(net.vars(), 0.01, 0.9).with_shards(3);
            let (l1, g1) = whole.loss_and_gradients(&net, &x, &y).unwrap();
            let (l3, g3) = split.loss_and_gradients(&net, &x, &y).unwrap();
            let (l1, l3) = (l1.to_scalar::<f32>().unwrap(), l3.to_scalar::<f32>().unwrap());
            assert!((l1 - l3).abs() <= 1e-5 * l1.abs(), "{kind:?}: loss {l1} vs {l3}");
            assert_eq!(g1.len(), g3.len());
            for (k, (a, b)) in g1.iter().zip(&g3).enumerate() {
                let (a, b) = (a.as_ref().unwrap(), b.as_ref().unwrap());
                let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                // (The attention's last bias gets no gradient: a softmax ignores a common shift.)
                let scale = a.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
                let worst = a.iter().zip(&b).fold(0f32, |m, (p, q)| m.max((p - q).abs()));
                assert!(
                    worst <= 1e-4 * scale,
                    "{kind:?} parameter {k}: off by {worst} of {scale}"
                );
            }
        }
    }

    #[test]
    fn returns_are_discounted_sums() {
        let r = discounted_returns(&[0.0, -0.1, 1.0], 0.5);
        assert_eq!(r, vec![-0.05 + 0.25, -0.1 + 0.5, 1.0]);
    }

    #[test]
    fn memory_overwrites_the_oldest_once_full() {
        let mut m = Memory::new(1, 2);
        for k in 0..3 {
            m.push(vec![k as f32; JOINT_DIM], k as f32);
        }
        assert_eq!(m.len(), 2);
        assert_eq!(m.values, vec![2.0, 1.0]);
    }

    #[test]
    fn bad_schedules_are_refused_with_the_flag_named() {
        let base = TrainRlArgs {
            il_episodes: Some(1),
            il_epochs: 1,
            rl_episodes: 0,
            train_batches: 1,
            batch: 10,
            epsilon_decay: 10,
            target_update: 5,
            capacity: 100,
            eval_every: 0,
            eval_episodes: 1,
            checkpoint_every: 0,
            seed: 1,
            ..TrainRlArgs::defaults("sarl")
        };
        let e = check_args(&TrainRlArgs {
            epsilon_start: 1.5,
            ..base.clone()
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("--epsilon-start 1.5"), "{e}");
        let e = check_args(&TrainRlArgs {
            rl_lr: -1.0,
            ..base.clone()
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("--rl-lr -1"), "{e}");
        let e = train(
            &TrainRlArgs {
                policy: "lstm".into(),
                ..base.clone()
            },
            None,
            None,
            Control::default(),
            &mut |_| {},
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("lstm"), "{e}");
        assert!(check_args(&base).is_ok());
    }
}
