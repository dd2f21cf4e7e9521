//! The resumable state of a `dpoom train-rl` run: CrowdNav's schedule is a million training
//! batches (10,000 episodes x 100), hours of one core, so a run must survive a stop (Ctrl-C,
//! SIGTERM, a reboot after a checkpoint) and continue exactly where it was.
//!
//! The file is safetensors (like the models): the network `net.*`, the target network
//! `target.*`, the optimiser's momentum buffers `velocity.K`, the replay memory
//! `memory.states` `[n, humans x 13]` and `memory.values` `[n]`, with JSON under
//! `dpoom.train_rl_state`: the schedule, the episode and case counters, the random
//! generator's position, the memory's write index, the curves so far and the wall time.
//! Resuming reproduces the uninterrupted run bit for bit (a test checks it).

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Context};
use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{CurveRow, EvalRow, Memory, MomentumSgd, RlRun, TrainRlArgs, IL_EPISODES};
use crate::nav::policy::tensor_file;
use crate::nav::policy::value::net::{ValueMeta, ValueNet};
use crate::nav::policy::value::JOINT_DIM;

/// The metadata key of state files.
pub const META_KEY: &str = "dpoom.train_rl_state";
/// Version of the state format.
pub const FORMAT_VERSION: u32 = 1;

/// Every number that decides what a run computes (not where it writes or how often it
/// reports or validates). A resumed run must have the same.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Schedule {
    pub policy: String,
    pub il_episodes: usize,
    pub il_epochs: usize,
    pub il_lr: f64,
    pub safety_space: f64,
    pub rl_episodes: usize,
    pub rl_lr: f64,
    pub train_batches: usize,
    pub batch: usize,
    pub epsilon_start: f64,
    pub epsilon_end: f64,
    pub epsilon_decay: usize,
    pub target_update: usize,
    pub capacity: usize,
    pub gamma: f64,
    pub seed: u64,
    /// Training threads (batch shards); states written before it existed ran on one.
    #[serde(default = "one")]
    pub threads: usize,
}

fn one() -> usize {
    1
}

impl Schedule {
    /// The schedule of `args`; `init` says whether the run starts from a given model (then
    /// imitation is skipped unless `--il-episodes` is given).
    pub fn of(args: &TrainRlArgs, init: bool) -> anyhow::Result<Self> {
        Ok(Self {
            policy: args.policy.clone(),
            il_episodes: args.il_episodes.unwrap_or(if init { 0 } else { IL_EPISODES }),
            il_epochs: args.il_epochs,
            il_lr: args.il_lr,
            safety_space: args.safety_space,
            rl_episodes: args.rl_episodes,
            rl_lr: args.rl_lr,
            train_batches: args.train_batches,
            batch: args.batch,
            epsilon_start: args.epsilon_start,
            epsilon_end: args.epsilon_end,
            epsilon_decay: args.epsilon_decay,
            target_update: args.target_update,
            capacity: args.capacity,
            gamma: args.gamma,
            seed: args.seed,
            threads: args.threads,
        })
    }

    /// How the model was made, for its metadata.
    pub fn source(&self) -> String {
        format!(
            "dpoom train-rl --policy {} --il-episodes {} --il-epochs {} --rl-episodes {} --train-batches {} \
             --batch {} --seed {} (CrowdNav circle crossing, holonomic, perfect perception)",
            self.policy, self.il_episodes, self.il_epochs, self.rl_episodes, self.train_batches, self.batch, self.seed
        )
    }

    /// The first field where `self` (this command) differs from `run` (the stopped run's), as
    /// a sentence naming the flag.
    pub fn difference(&self, run: &Schedule) -> Option<String> {
        let (Ok(serde_json::Value::Object(mine)), Ok(serde_json::Value::Object(theirs))) =
            (serde_json::to_value(self), serde_json::to_value(run))
        else {
            return Some("the schedules cannot be compared".into());
        };
        mine.iter().find_map(|(k, v)| {
            let w = theirs.get(k)?;
            (v != w).then(|| {
                format!(
                    "--{} is {v} in this command but {w} in the stopped run: a resumed run keeps its schedule \
                     (repeat the original command with --resume)",
                    k.replace('_', "-")
                )
            })
        })
    }
}

/// The random generator's exact position (ChaCha8: seed, stream, word position).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RngState {
    /// The 32-byte seed as hex.
    seed: String,
    stream: u64,
    /// A u128, as decimal text (JSON numbers stop at 2^53 in most readers).
    word_pos: String,
}

impl RngState {
    fn of(rng: &ChaCha8Rng) -> Self {
        Self {
            seed: rng.get_seed().iter().map(|b| format!("{b:02x}")).collect(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    fn restore(&self) -> anyhow::Result<ChaCha8Rng> {
        let hex = self.seed.as_bytes();
        if hex.len() != 64 {
            bail!("the random generator's seed has {} hex digits, not 64", hex.len());
        }
        let mut seed = [0u8; 32];
        for (k, pair) in hex.chunks(2).enumerate() {
            let text = std::str::from_utf8(pair).unwrap_or("??");
            seed[k] = u8::from_str_radix(text, 16)
                .with_context(|| format!("the random generator's seed holds `{text}`, not hex"))?;
        }
        let pos: u128 = self
            .word_pos
            .parse()
            .with_context(|| format!("the random generator's word_pos `{}` is not a number", self.word_pos))?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(pos);
        Ok(rng)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StateMeta {
    format_version: u32,
    schedule: Schedule,
    net: ValueMeta,
    episodes_done: usize,
    case: u64,
    rng: RngState,
    memory_humans: usize,
    memory_next: usize,
    velocities: usize,
    curve: Vec<CurveRow>,
    evals: Vec<EvalRow>,
    wall_s: f64,
}

/// Writes the run's state atomically (a `.part` file renamed into place).
pub(crate) fn save(run: &RlRun, wall_s: f64, path: &Path) -> anyhow::Result<()> {
    let mut tensors: HashMap<String, Tensor> = HashMap::new();
    for (prefix, net) in [("net", &run.net), ("target", &run.target)] {
        for (name, t) in net.tensors() {
            tensors.insert(format!("{prefix}.{name}"), t);
        }
    }
    let velocities = run.opt.velocities();
    for (k, v) in velocities.iter().enumerate() {
        if let Some(v) = v {
            tensors.insert(format!("velocity.{k}"), v.clone());
        }
    }
    let m = &run.memory;
    if !m.is_empty() {
        let width = m.humans * JOINT_DIM;
        let flat: Vec<f32> = m.states.iter().flatten().copied().collect();
        tensors.insert(
            "memory.states".into(),
            Tensor::from_vec(flat, (m.len(), width), &Device::Cpu)?,
        );
        tensors.insert(
            "memory.values".into(),
            Tensor::from_vec(m.values.clone(), m.len(), &Device::Cpu)?,
        );
    }
    let meta = StateMeta {
        format_version: FORMAT_VERSION,
        schedule: run.schedule.clone(),
        net: run.net.meta().clone(),
        episodes_done: run.episodes_done,
        case: run.case,
        rng: RngState::of(&run.rng),
        memory_humans: m.humans,
        memory_next: m.next,
        velocities: velocities.len(),
        curve: run.curve.clone(),
        evals: run.evals.clone(),
        wall_s,
    };
    let json = serde_json::to_string(&meta)?;
    let bytes = tensor_file::encode(&tensors, META_KEY, json)?;
    super::super::write_atomically(path, &bytes)
}

/// Reads a state written by [`save`] for a command whose schedule is `schedule`; every part is
/// checked, and a changed schedule is refused with the flag named.
pub(crate) fn load(path: &Path, schedule: &Schedule) -> anyhow::Result<RlRun> {
    let origin = path.display().to_string();
    let bytes = std::fs::read(path).with_context(|| format!("reading the training state {origin}"))?;
    let (json, tensors) = tensor_file::decode(
        &bytes,
        &origin,
        META_KEY,
        "not a train-rl state; it is written next to --out while a run goes",
    )?;
    let meta: StateMeta =
        serde_json::from_str(&json).with_context(|| format!("{origin}: `{META_KEY}` is not valid"))?;
    if meta.format_version != FORMAT_VERSION {
        bail!(
            "{origin}: state format_version {} (this build reads {FORMAT_VERSION})",
            meta.format_version
        );
    }
    if let Some(d) = schedule.difference(&meta.schedule) {
        bail!("{origin}: {d}");
    }
    if meta.episodes_done > meta.schedule.rl_episodes {
        bail!(
            "{origin}: {} episodes done of a {}-episode schedule",
            meta.episodes_done,
            meta.schedule.rl_episodes
        );
    }
    let part = |prefix: &str| -> HashMap<String, Tensor> {
        tensors
            .iter()
            .filter_map(|(k, t)| k.strip_prefix(prefix).map(|n| (n.to_string(), t.clone())))
            .collect()
    };
    let net =
        ValueNet::from_tensors(meta.net.clone(), &part("net.")).with_context(|| format!("{origin}: the network"))?;
    let target = ValueNet::from_tensors(meta.net.clone(), &part("target."))
        .with_context(|| format!("{origin}: the target network"))?;
    let mut opt = MomentumSgd::new(net.vars(), meta.schedule.rl_lr, 0.9).with_shards(meta.schedule.threads);
    let velocity: Vec<Option<Tensor>> = (0..meta.velocities)
        .map(|k| tensors.get(&format!("velocity.{k}")).cloned())
        .collect();
    opt.set_velocities(velocity)
        .with_context(|| format!("{origin}: the optimiser"))?;
    let width = meta.memory_humans * JOINT_DIM;
    let mut memory = Memory::new(meta.memory_humans, meta.schedule.capacity);
    match (tensors.get("memory.states"), tensors.get("memory.values")) {
        (Some(states), Some(values)) => {
            let values = values.to_vec1::<f32>()?;
            let (n, w) = states
                .dims2()
                .with_context(|| format!("{origin}: memory.states must be [n, {width}]"))?;
            if w != width || n != values.len() || n > meta.schedule.capacity {
                bail!(
                    "{origin}: memory.states is [{n}, {w}] with {} values; this run needs [n <= {}, {width}] and n values",
                    values.len(),
                    meta.schedule.capacity
                );
            }
            memory.states = states.to_vec2::<f32>()?;
            memory.values = values;
        }
        (None, None) => {}
        _ => bail!("{origin}: the replay memory has states without values or values without states"),
    }
    if meta.memory_next >= memory.capacity || (memory.len() < memory.capacity && meta.memory_next != memory.len()) {
        bail!(
            "{origin}: the memory's write index {} does not fit {} states of {}",
            meta.memory_next,
            memory.len(),
            memory.capacity
        );
    }
    memory.next = meta.memory_next;
    Ok(RlRun {
        schedule: meta.schedule,
        net,
        target,
        opt,
        memory,
        rng: meta
            .rng
            .restore()
            .with_context(|| format!("{origin}: the random generator"))?,
        case: meta.case,
        episodes_done: meta.episodes_done,
        curve: meta.curve,
        evals: meta.evals,
        wall_before_s: meta.wall_s,
    })
}
