//! How much of the expert's labels near obstacles could any function of the student's input
//! explain? For every demonstration window whose last step has a lane dead-end or side sector
//! nearer than `NEAR_M`, the `K` nearest windows of the other files (standardised inputs,
//! Euclidean) predict its label by their mean; the residual against the label's variance over
//! the near windows bounds what a network fed these inputs could fit (a nearest-neighbour
//! estimate: finite data makes it an overestimate of the noise, the same for every data set of
//! a similar size).
//!
//! `cargo run --release --example label_knn -- DIR [NEAR_M] [K] [PREFIX]` (native-memory demos,
//! e.g. `dpoom train --save-demos DIR`; PREFIX keeps only files whose name starts with it).

use std::path::PathBuf;

use dpoom::app::train::demos::load_demos;
use dpoom::app::train::fit::normalisation;
use dpoom::config::Config;
use dpoom::nav::policy::il::{LayoutSpec, MemorySpec};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let dir = PathBuf::from(args.get(1).map(String::as_str).unwrap_or("."));
    let near_m: f32 = args.get(2).map_or(Ok(0.8), |s| s.parse())?;
    let k: usize = args.get(3).map_or(Ok(5), |s| s.parse())?;
    let prefix = args.get(4).cloned().unwrap_or_default();
    let spec = LayoutSpec::native_memory(4, Config::default().morp.lanes, MemorySpec::default());
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with(&prefix)))
        .collect();
    paths.sort();
    let demos = load_demos(&paths, Some(&spec))?;
    // The near windows and their files.
    let mut near = Vec::new();
    let mut file: Vec<usize> = Vec::new();
    let mut all = 0usize;
    for (i, d) in demos.iter().enumerate() {
        for s in d.windows(&spec)? {
            all += 1;
            if s.clearance_m < near_m {
                near.push(s);
                file.push(i);
            }
        }
    }
    let n = near.len();
    anyhow::ensure!(n > k + 1, "only {n} near windows");
    // Standardise each input dimension over the near windows, as training does.
    let (mean, std) = normalisation(&near, near[0].x.len());
    let ys: Vec<[f32; 2]> = near.iter().map(|s| s.y).collect();
    let xs: Vec<Vec<f32>> = near
        .into_iter()
        .map(|s| {
            s.x.iter()
                .zip(&mean)
                .zip(&std)
                .map(|((v, m), sd)| (v - m) / sd)
                .collect()
        })
        .collect();
    let label_var = |c: usize| {
        let m = ys.iter().map(|y| y[c] as f64).sum::<f64>() / n as f64;
        ys.iter().map(|y| (y[c] as f64 - m).powi(2)).sum::<f64>() / n as f64
    };
    let (var_v, var_w) = (label_var(0), label_var(1));
    let stride = (n / 2000).max(1);
    let (mut res_v, mut res_w, mut q) = (0f64, 0f64, 0usize);
    // Nearest neighbour's distance and |d omega| to it, for the closest and farthest halves.
    let mut nn: Vec<(f32, f32)> = Vec::new();
    for a in (0..n).step_by(stride) {
        let mut best: Vec<(f32, usize)> = Vec::with_capacity(k + 1);
        for b in 0..n {
            if file[b] == file[a] {
                continue;
            }
            let d: f32 = xs[a].iter().zip(&xs[b]).map(|(p, r)| (p - r) * (p - r)).sum();
            if best.len() < k || d < best[best.len() - 1].0 {
                let at = best.partition_point(|e| e.0 <= d);
                best.insert(at, (d, b));
                best.truncate(k);
            }
        }
        if best.len() < k {
            continue;
        }
        let mv = best.iter().map(|e| ys[e.1][0] as f64).sum::<f64>() / k as f64;
        let mw = best.iter().map(|e| ys[e.1][1] as f64).sum::<f64>() / k as f64;
        res_v += (ys[a][0] as f64 - mv).powi(2);
        res_w += (ys[a][1] as f64 - mw).powi(2);
        nn.push((best[0].0.sqrt(), (ys[a][1] - ys[best[0].1][1]).abs()));
        q += 1;
    }
    let (res_v, res_w) = (res_v / q as f64, res_w / q as f64);
    // E[(y - mean of k)^2] = noise (1 + 1/k) when the neighbours share the query's mean.
    let noise = |r: f64| r / (1.0 + 1.0 / k as f64);
    nn.sort_by(|a, b| a.0.total_cmp(&b.0));
    let half = nn.len() / 2;
    let mean_dw = |s: &[(f32, f32)]| s.iter().map(|e| e.1 as f64).sum::<f64>() / s.len().max(1) as f64;
    println!(
        "{}: {} files, {all} windows, {n} near (< {near_m} m), {q} queries, k {k}",
        dir.display(),
        demos.len()
    );
    println!(
        "omega: label sd {:.3} rad/s, kNN residual rms {:.3}, noise sd ~{:.3}, explainable {:.0}%",
        var_w.sqrt(),
        res_w.sqrt(),
        noise(res_w).sqrt(),
        100.0 * (1.0 - noise(res_w) / var_w)
    );
    println!(
        "v:     label sd {:.3} m/s, kNN residual rms {:.3}, noise sd ~{:.3}, explainable {:.0}%",
        var_v.sqrt(),
        res_v.sqrt(),
        noise(res_v).sqrt(),
        100.0 * (1.0 - noise(res_v) / var_v)
    );
    println!(
        "nearest neighbour: closest half (dist <= {:.2}) mean |d omega| {:.3} rad/s; farther half {:.3}",
        nn.get(half).map_or(0.0, |e| e.0),
        mean_dw(&nn[..half]),
        mean_dw(&nn[half..])
    );
    Ok(())
}
