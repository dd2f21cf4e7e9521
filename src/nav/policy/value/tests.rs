use std::collections::HashMap;

use candle_core::{Device, Tensor};
use proptest::prelude::*;

use super::net::{Kind, NetError, ValueMeta, ValueNet};
use super::*;

fn meta(kind: Kind) -> ValueMeta {
    ValueMeta::crowdnav(kind, "test")
}

fn robot_at_origin() -> SelfState {
    SelfState {
        px: 0.0,
        py: 0.0,
        vx: 0.0,
        vy: 0.0,
        radius_m: 0.3,
        gx: 0.0,
        gy: 4.0,
        v_pref_mps: 1.0,
        theta_rad: std::f64::consts::FRAC_PI_2,
    }
}

/// A network whose value is the constant `c` whatever the input (zero weights, last bias `c`).
fn constant_net(kind: Kind, c: f32) -> ValueNet {
    let net = ValueNet::init(meta(kind), 1).unwrap();
    let mut t = HashMap::new();
    for (name, tensor) in net.tensors() {
        let zeros = tensor.zeros_like().unwrap();
        t.insert(name, zeros);
    }
    let last = match kind {
        Kind::Cadrl => "value.3.bias",
        Kind::Sarl => "mlp3.3.bias",
    };
    t.insert(last.into(), Tensor::from_vec(vec![c], 1, &Device::Cpu).unwrap());
    ValueNet::from_tensors(meta(kind), &t).unwrap()
}

#[test]
fn rotation_puts_the_goal_on_the_x_axis() {
    // Robot at the origin heading +y to a goal 4 m up; a human 2 m ahead walking at it.
    let s = SelfState {
        vx: 0.0,
        vy: 0.5,
        ..robot_at_origin()
    };
    let h = HumanState {
        px: 0.0,
        py: 2.0,
        vx: 0.0,
        vy: -1.0,
        radius_m: 0.3,
    };
    let j = rotate(&s, &h, true);
    let want = [4.0, 1.0, 0.0, 0.3, 0.5, 0.0, 2.0, 0.0, -1.0, 0.0, 0.3, 2.0, 0.6];
    for (k, (a, b)) in j.iter().zip(want).enumerate() {
        assert!((a - b).abs() < 1e-6, "element {k}: {a} vs {b}");
    }
    // A human on the robot's left (-x in the world when facing +y) is at +y in the goal frame.
    let left = rotate(&s, &HumanState { px: -1.0, py: 0.0, ..h }, true);
    assert!((left[6]).abs() < 1e-6 && (left[7] - 1.0).abs() < 1e-6, "{left:?}");
    // A unicycle's heading is relative to the goal direction.
    let uni = rotate(&SelfState { theta_rad: 0.0, ..s }, &h, false);
    assert!((uni[2] + std::f32::consts::FRAC_PI_2).abs() < 1e-6);
}

#[test]
fn action_space_is_crowdnavs() {
    let a = ActionSpace::crowdnav(1.0, true);
    assert_eq!(a.len(), 81);
    assert_eq!(a.actions[0], Action::STOP_XY);
    let speeds: Vec<f64> = a.actions.iter().map(|x| action_velocity(*x, 0.0).norm()).collect();
    let top = speeds.iter().cloned().fold(0.0, f64::max);
    assert!((top - 1.0).abs() < 1e-12, "top speed {top}");
    // The slowest non-zero speed: (e^0.2 - 1) / (e - 1).
    let slow = (0.2f64.exp() - 1.0) / (std::f64::consts::E - 1.0);
    assert!(speeds[1..].iter().all(|s| *s >= slow - 1e-12));
    let u = ActionSpace::crowdnav(0.5, false);
    assert_eq!(u.len(), 81);
    for x in &u.actions {
        let Action::Rot { v, rotation_rad } = *x else {
            panic!("unicycle space holds {x:?}")
        };
        assert!(v <= 0.5 + 1e-12 && rotation_rad.abs() <= std::f64::consts::FRAC_PI_4 + 1e-12);
    }
}

#[test]
fn reward_is_crowdnavs() {
    let r = RewardParams::default();
    let s = robot_at_origin();
    let human = |x: f64| HumanState {
        px: x,
        py: 0.0,
        vx: 0.0,
        vy: 0.0,
        radius_m: 0.3,
    };
    assert_eq!(lookahead_reward(&s, &[human(0.5)], &r, 0.25), -0.25);
    assert_eq!(lookahead_reward(&s, &[human(3.0)], &r, 0.25), 0.0);
    // 0.1 m apart: (0.1 - 0.2) * 0.5 * 0.25.
    let d = lookahead_reward(&s, &[human(0.7)], &r, 0.25);
    assert!((d + 0.0125).abs() < 1e-12, "{d}");
    let at_goal = SelfState { py: 3.9, ..s };
    assert_eq!(lookahead_reward(&at_goal, &[human(3.0)], &r, 0.25), 1.0);
}

#[test]
fn cadrl_is_the_minimum_over_humans() {
    let net = ValueNet::init(meta(Kind::Cadrl), 7).unwrap();
    let s = robot_at_origin();
    let hs: Vec<HumanState> = (0..4)
        .map(|k| HumanState {
            px: k as f64 - 1.5,
            py: 1.0 + k as f64,
            vx: 0.3,
            vy: -0.2 * k as f64,
            radius_m: 0.3,
        })
        .collect();
    let joint: Vec<f32> = hs.iter().flat_map(|h| rotate(&s, h, true)).collect();
    let crowd = net.values(&joint, 1, 4).unwrap()[0];
    let each: Vec<f32> = joint
        .chunks(JOINT_DIM)
        .map(|j| net.values(j, 1, 1).unwrap()[0])
        .collect();
    let min = each.iter().cloned().fold(f32::INFINITY, f32::min);
    assert!((crowd - min).abs() < 1e-6, "{crowd} vs {each:?}");
    assert!(
        each.iter().any(|v| (v - min).abs() > 1e-4),
        "the humans must differ for the test to mean something"
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    /// SARL pools the crowd with attention: the order of the humans does not matter.
    #[test]
    fn sarl_is_permutation_invariant(seed in 0u64..1000, rot in 1usize..5) {
        let net = ValueNet::init(meta(Kind::Sarl), seed).unwrap();
        let s = robot_at_origin();
        let hs: Vec<HumanState> = (0..5)
            .map(|k| HumanState { px: (k as f64 * 1.3 + seed as f64 * 0.01).sin() * 3.0, py: k as f64 * 0.7,
                vx: 0.1 * k as f64, vy: -0.4, radius_m: 0.3 })
            .collect();
        let mut perm = hs.clone();
        perm.rotate_left(rot);
        let a: Vec<f32> = hs.iter().flat_map(|h| rotate(&s, h, true)).collect();
        let b: Vec<f32> = perm.iter().flat_map(|h| rotate(&s, h, true)).collect();
        let va = net.values(&a, 1, 5).unwrap()[0];
        let vb = net.values(&b, 1, 5).unwrap()[0];
        prop_assert!((va - vb).abs() < 1e-5, "{} vs {}", va, vb);
    }
}

#[test]
fn a_batch_scores_each_crowd_alone() {
    for kind in [Kind::Cadrl, Kind::Sarl] {
        let net = ValueNet::init(meta(kind), 3).unwrap();
        let s = robot_at_origin();
        let crowd = |dx: f64| -> Vec<f32> {
            (0..3)
                .flat_map(|k| {
                    rotate(
                        &s,
                        &HumanState {
                            px: dx + k as f64,
                            py: 1.0,
                            vx: 0.0,
                            vy: 0.5,
                            radius_m: 0.3,
                        },
                        true,
                    )
                })
                .collect()
        };
        let (a, b) = (crowd(-2.0), crowd(1.0));
        let both: Vec<f32> = a.iter().chain(&b).copied().collect();
        let v = net.values(&both, 2, 3).unwrap();
        assert!((v[0] - net.values(&a, 1, 3).unwrap()[0]).abs() < 1e-6, "{kind:?}");
        assert!((v[1] - net.values(&b, 1, 3).unwrap()[0]).abs() < 1e-6, "{kind:?}");
    }
}

#[test]
fn files_round_trip_and_bad_files_are_refused() {
    let net = ValueNet::init(meta(Kind::Sarl), 11).unwrap();
    let bytes = net.to_bytes().unwrap();
    let back = ValueNet::from_bytes(&bytes, "mem").unwrap();
    assert_eq!(back.meta(), net.meta());
    let s = robot_at_origin();
    let h = HumanState {
        px: 1.0,
        py: 2.0,
        vx: -0.5,
        vy: 0.0,
        radius_m: 0.3,
    };
    let j = rotate(&s, &h, true);
    assert_eq!(net.values(&j, 1, 1).unwrap(), back.values(&j, 1, 1).unwrap());

    // A CADRL file read as SARL tensors: the missing tensor is named.
    let cadrl = ValueNet::init(meta(Kind::Cadrl), 1).unwrap();
    let err = ValueNet::from_tensors(meta(Kind::Sarl), &cadrl.tensors()).unwrap_err();
    assert!(
        matches!(&err, NetError::Tensor { name, .. } if name == "mlp1.0.weight"),
        "{err}"
    );
    // A wrong shape.
    let mut t = cadrl.tensors();
    t.insert(
        "value.1.bias".into(),
        Tensor::zeros(7, candle_core::DType::F32, &Device::Cpu).unwrap(),
    );
    let err = ValueNet::from_tensors(meta(Kind::Cadrl), &t).unwrap_err().to_string();
    assert!(err.contains("value.1.bias") && err.contains("[7]"), "{err}");
    // A stray tensor.
    let mut t = cadrl.tensors();
    t.insert(
        "extra".into(),
        Tensor::zeros(1, candle_core::DType::F32, &Device::Cpu).unwrap(),
    );
    let err = ValueNet::from_tensors(meta(Kind::Cadrl), &t).unwrap_err().to_string();
    assert!(err.contains("extra"), "{err}");
    // Non-finite weights.
    let mut t = cadrl.tensors();
    t.insert(
        "value.3.bias".into(),
        Tensor::from_vec(vec![f32::NAN], 1, &Device::Cpu).unwrap(),
    );
    assert!(ValueNet::from_tensors(meta(Kind::Cadrl), &t).is_err());
    // Not a value model at all, and garbage.
    let err = ValueNet::from_bytes(b"not safetensors", "junk.bin")
        .unwrap_err()
        .to_string();
    assert!(err.contains("junk.bin"), "{err}");
    // Truncated.
    assert!(ValueNet::from_bytes(&bytes[..bytes.len() / 2], "half").is_err());
    // Bad inputs to a forward.
    assert!(net.values(&j, 1, 2).is_err());
    let mut bad = j;
    bad[0] = f32::NAN;
    assert!(net.values(&bad, 1, 1).is_err());
}

#[test]
fn lookahead_avoids_an_immediate_collision_and_takes_the_goal() {
    // With a constant value the choice is the lookahead reward alone.
    for kind in [Kind::Cadrl, Kind::Sarl] {
        let policy = ValuePolicy::new(constant_net(kind, 0.1), 1.0);
        let s = robot_at_origin();
        // A human 0.7 m ahead walking at the robot at 1 m/s: standing still collides.
        let h = HumanState {
            px: 0.0,
            py: 0.7,
            vx: 0.0,
            vy: -1.0,
            radius_m: 0.3,
        };
        let mut scratch = Vec::new();
        let c = policy.choose(&s, &[h], &mut scratch).unwrap();
        let next = propagate_self(&s, c.action, policy.dt_s);
        let hn = propagate_human(&h, policy.dt_s);
        assert!(
            lookahead_reward(&next, &[hn], &policy.reward, policy.dt_s) > -0.25,
            "{kind:?} chose {:?}",
            c.action
        );
        // Standing still would have collided (the test means something).
        let stay = propagate_self(&s, Action::STOP_XY, policy.dt_s);
        assert_eq!(lookahead_reward(&stay, &[hn], &policy.reward, policy.dt_s), -0.25);

        // 0.2 m from the goal with a human far away: the action that reaches it.
        let near = SelfState { py: 3.8, ..s };
        let far = HumanState {
            px: 3.0,
            py: -3.0,
            vx: 0.0,
            vy: 0.0,
            radius_m: 0.3,
        };
        let c = policy.choose(&near, &[far], &mut scratch).unwrap();
        assert!((c.value - (1.0 + policy.gamma.powf(0.25) * 0.1)).abs() < 1e-6, "{c:?}");
    }
}

#[test]
fn no_human_in_view_goes_straight_to_the_goal() {
    let policy = ValuePolicy::new(ValueNet::init(meta(Kind::Sarl), 2).unwrap(), 1.0);
    let c = policy.choose(&robot_at_origin(), &[], &mut Vec::new()).unwrap();
    let v = action_velocity(c.action, 0.0);
    assert!((v.x).abs() < 1e-9 && (v.y - 1.0).abs() < 1e-9, "{v:?}");
    assert!(c.value.is_nan());
}

#[test]
fn scaled_choice_is_the_same_encounter_in_another_time_unit() {
    // A robot at 0.26 m/s among humans at 0.26 m/s decides as a 1 m/s robot among 1 m/s humans,
    // with its velocity scaled back.
    let policy = ValuePolicy::new(ValueNet::init(meta(Kind::Sarl), 5).unwrap(), 1.0);
    let fast = SelfState {
        vy: 0.8,
        ..robot_at_origin()
    };
    let h = HumanState {
        px: 0.5,
        py: 2.0,
        vx: -0.5,
        vy: -0.5,
        radius_m: 0.3,
    };
    let k = 0.26;
    let slow = SelfState {
        vy: 0.8 * k,
        v_pref_mps: k,
        ..fast
    };
    let hs = HumanState {
        vx: h.vx * k,
        vy: h.vy * k,
        ..h
    };
    let mut scratch = Vec::new();
    let a = policy.choose(&fast, &[h], &mut scratch).unwrap();
    let b = policy.choose_scaled(&slow, &[hs], k, &mut scratch).unwrap();
    assert_eq!(a.index, b.index);
    let (va, vb) = (action_velocity(a.action, 0.0), action_velocity(b.action, 0.0));
    assert!((va * k - vb).norm() < 1e-9, "{va:?} {vb:?}");
}

#[test]
fn kinds_parse_and_refuse_unknown() {
    assert_eq!(Kind::parse("cadrl").unwrap(), Kind::Cadrl);
    assert_eq!(Kind::parse("sarl").unwrap(), Kind::Sarl);
    assert!(Kind::parse("lstm-rl").unwrap_err().to_string().contains("lstm-rl"));
}

/// SARL's forward against a plain reference written from the architecture's definition (the
/// attention MLP applied to the concatenation `[e_i, mean(e)]`), so the factored first
/// attention layer cannot drift from it.
#[test]
fn sarl_matches_a_plain_reference_forward() {
    // Fresh weights, with the attention and the per-human features scaled up: at PyTorch's
    // initialisation the softmax is nearly uniform and the humans' features alike, so the
    // value would hardly depend on the attention at all.
    let fresh = ValueNet::init(meta(Kind::Sarl), 21).unwrap();
    let t: HashMap<String, Tensor> = fresh
        .tensors()
        .into_iter()
        .map(|(name, w)| {
            let gain = if name.starts_with("attention") {
                8.0
            } else if name.starts_with("mlp2") {
                4.0
            } else {
                1.0
            };
            let scaled = (w * gain).unwrap();
            (name, scaled)
        })
        .collect();
    let net = ValueNet::from_tensors(meta(Kind::Sarl), &t).unwrap();
    let layer = |name: &str| -> (Vec<Vec<f32>>, Vec<f32>) {
        (
            t[&format!("{name}.weight")].to_vec2::<f32>().unwrap(),
            t[&format!("{name}.bias")].to_vec1::<f32>().unwrap(),
        )
    };
    let dense = |x: &[f32], name: &str, relu: bool| -> Vec<f32> {
        let (w, b) = layer(name);
        w.iter()
            .zip(&b)
            .map(|(row, bias)| {
                let v = row.iter().zip(x).map(|(a, b)| a * b).sum::<f32>() + bias;
                if relu {
                    v.max(0.0)
                } else {
                    v
                }
            })
            .collect()
    };
    let mlp = |x: &[f32], part: &str, layers: usize, last_relu: bool| -> Vec<f32> {
        let mut h = x.to_vec();
        for k in 0..layers {
            h = dense(&h, &format!("{part}.{k}"), k + 1 < layers || last_relu);
        }
        h
    };
    let s = robot_at_origin();
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let humans: Vec<HumanState> = (0..4)
        .map(|_| HumanState {
            px: rng.random_range(-3.0..3.0),
            py: rng.random_range(-3.0..3.0),
            vx: rng.random_range(-1.0..1.0),
            vy: rng.random_range(-1.0..1.0),
            radius_m: 0.3,
        })
        .collect();
    let joints: Vec<Vec<f32>> = humans.iter().map(|h| rotate(&s, h, true).to_vec()).collect();
    let e: Vec<Vec<f32>> = joints.iter().map(|j| mlp(j, "mlp1", 2, true)).collect();
    let hs: Vec<Vec<f32>> = e.iter().map(|x| mlp(x, "mlp2", 2, false)).collect();
    let mean: Vec<f32> = (0..100)
        .map(|k| e.iter().map(|x| x[k]).sum::<f32>() / e.len() as f32)
        .collect();
    let scores: Vec<f32> = e
        .iter()
        .map(|x| mlp(&[x.as_slice(), &mean].concat(), "attention", 3, false)[0])
        .collect();
    let top = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let z: f32 = scores.iter().map(|v| (v - top).exp()).sum();
    let feature: Vec<f32> = (0..50)
        .map(|k| hs.iter().zip(&scores).map(|(h, sc)| h[k] * (sc - top).exp() / z).sum())
        .collect();
    let want = mlp(&[&joints[0][..SELF_DIM], feature.as_slice()].concat(), "mlp3", 4, false)[0];
    let flat: Vec<f32> = joints.concat();
    let got = net.values(&flat, 1, humans.len()).unwrap()[0];
    assert!((got - want).abs() < 1e-4 * want.abs().max(1.0), "{got} vs {want}");
}
