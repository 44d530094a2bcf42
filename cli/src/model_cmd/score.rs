//! `sentinel score`: per-window scores of a bundle, by the agent's scorer or burn.

use super::*;

/// Which forward computes the reconstructions in `sentinel score`.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engine {
    /// The model crate's burn forward (CPU).
    Burn,
    /// The agent's allocation-free f32 scorer.
    Scorer,
}

/// Options of `sentinel score`.
#[derive(clap::Args, Debug)]
pub struct ScoreCmd {
    /// The signed bundle.
    #[arg(long, value_name = "BUNDLE")]
    model: PathBuf,
    /// Trusted trainer public key (without it the bundle's own signer is used, with a warning).
    #[arg(long, value_name = "PUBLIC_KEY")]
    trust: Option<PublicKey>,
    /// voraus-AD parquet (raw values of the model's inputs, windowed and normalized here) or
    /// safetensors with a tensor `x` of shape (n, T, N + C), already normalized: each step's N
    /// reconstructed channels, then its C context channels (C = 0 for a torque-only model).
    #[arg(long, value_name = "FILE")]
    data: PathBuf,
    /// Output: `.json` (per-window records) or `.safetensors` (tensors `error`, `score`,
    /// `contributions` (n, N), `joint_contributions` (n, 6), `reconstruction` (n, T, N),
    /// `input` (n, T, N, normalized), `sample` and `window` (n, ids)).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Which forward to use.
    #[arg(long, value_enum, default_value = "scorer")]
    engine: Engine,
}

pub fn score(cmd: ScoreCmd) -> anyhow::Result<()> {
    use sentinel_model::data::Windows;
    use sentinel_protocol::channels::{JointMap, N_JOINTS};
    let model = load_model(&cmd.model, cmd.trust)?;
    let t = model.windowing.length;
    let (n_rec, n_ctx) = model.shape();
    let (windows, origin) = read_windows(&cmd, &model)?;
    let device = sentinel_model::cpu_device();
    let started = Instant::now();
    let (errors, scores, contributions, reconstruction) = match cmd.engine {
        Engine::Burn => {
            let s = model.score_windows(&windows, &device, Sampling::Deterministic);
            (
                s.errors.errors,
                s.scores,
                s.errors.contributions,
                s.reconstructions.data,
            )
        }
        Engine::Scorer => {
            let verified_weights = sentinel_model::export::to_weights(&model.generator);
            let m = model.manifest(FleetId::new("offline")?, RobotId::new("offline")?, 1, 0);
            let generator = sentinel_scorer::Generator::from_weights(
                &m.architecture,
                n_rec,
                n_ctx,
                t,
                &verified_weights,
            )?;
            let mut scorer =
                sentinel_scorer::Scorer::new(generator, &m.normalization, &m.calibration, 1);
            let mut rec = Windows::empty(t, n_rec, 0);
            for i in 0..windows.len() {
                rec.data
                    .extend_from_slice(scorer.reconstruct_normalized(&windows.interleaved(i))?);
            }
            let we = sentinel_model::inference::window_errors(&windows, &rec);
            let scores =
                sentinel_model::calibration::window_scores(&model.calibration, &windows, &rec);
            (we.errors, scores, we.contributions, rec.data)
        }
    };
    let elapsed = started.elapsed().as_secs_f64();
    let joint_map = JointMap::of(&model.inputs.reconstructed);
    let joints: Vec<[f32; N_JOINTS]> = contributions.iter().map(|c| joint_map.shares(c)).collect();
    let n = errors.len();
    if cmd.out.extension().is_some_and(|e| e == "safetensors") {
        let mut w = sentinel_protocol::bundle::Weights::new();
        w.insert("error", vec![n], errors.clone())?;
        w.insert("score", vec![n], scores.clone())?;
        w.insert(
            "contributions",
            vec![n, n_rec],
            contributions.iter().flatten().copied().collect(),
        )?;
        w.insert(
            "joint_contributions",
            vec![n, N_JOINTS],
            joints.iter().flatten().copied().collect(),
        )?;
        w.insert("reconstruction", vec![n, t, n_rec], reconstruction)?;
        // What was scored, so the file stands on its own: the normalized input windows and
        // where each came from (sample id, -1 for safetensors input, and window index).
        w.insert("input", vec![n, t, n_rec], windows.data.clone())?;
        w.insert(
            "sample",
            vec![n],
            origin.iter().map(|o| o.0 as f32).collect(),
        )?;
        w.insert(
            "window",
            vec![n],
            origin.iter().map(|o| o.1 as f32).collect(),
        )?;
        std::fs::write(&cmd.out, w.to_safetensors())?;
    } else {
        let records: Vec<_> = (0..n)
            .map(|i| {
                serde_json::json!({
                    "sample": origin[i].0, "window": origin[i].1, "error": errors[i], "score": scores[i],
                    "alarm": scores[i] > model.calibration.threshold, "joint_contributions": joints[i],
                    "channel_contributions": contributions[i],
                    "reconstruction": &reconstruction[i * t * n_rec..(i + 1) * t * n_rec],
                })
            })
            .collect();
        let doc = serde_json::json!({ "threshold": model.calibration.threshold, "engine": format!("{:?}", cmd.engine).to_lowercase(), "windows": records });
        std::fs::write(&cmd.out, serde_json::to_vec(&doc)?)?;
    }
    let alarms = scores
        .iter()
        .filter(|s| **s > model.calibration.threshold)
        .count();
    println!(
        "scored {n} windows with {:?} in {elapsed:.2} s ({:.3} ms/window): {alarms} above threshold {:.3}; wrote {}",
        cmd.engine,
        1e3 * elapsed / n.max(1) as f64,
        model.calibration.threshold,
        cmd.out.display()
    );
    Ok(())
}

/// The windows `cmd.data` holds for `model` (a safetensors `x` of normalized windows, or any
/// data set), each with where it came from: (sample id, -1 for safetensors input; window index).
fn read_windows(
    cmd: &ScoreCmd,
    model: &TrainedModel,
) -> anyhow::Result<(sentinel_model::data::Windows, Vec<(i64, usize)>)> {
    use sentinel_model::data::Windows;
    let t = model.windowing.length;
    let (n_rec, n_ctx) = model.shape();
    let is_safetensors = cmd.data.extension().is_some_and(|e| e == "safetensors");
    if is_safetensors {
        let bytes =
            std::fs::read(&cmd.data).with_context(|| format!("reading {}", cmd.data.display()))?;
        let w = sentinel_protocol::bundle::Weights::from_safetensors(&bytes)?;
        let Some(x) = w.get("x") else {
            bail!("{} has no tensor named x", cmd.data.display())
        };
        let width = n_rec + n_ctx;
        if x.shape.len() != 3 || x.shape[1] != t || x.shape[2] != width {
            bail!(
                "x has shape {:?}; the model needs (n, {t}, {width}): {n_rec} reconstructed and {n_ctx} context channels per step",
                x.shape
            );
        }
        let n = x.shape[0];
        Ok((
            Windows::from_interleaved(&x.data, t, n_rec, n_ctx),
            (0..n).map(|i| (-1, i)).collect(),
        ))
    } else {
        let samples = read_data(
            &DataArgs {
                data: cmd.data.clone(),
                rate: model.rate,
                rest_reference: false,
                topic: sentinel_dataset::rosbag::DEFAULT_TOPIC.into(),
                joints: (!model.joints.is_empty()).then(|| model.joints.clone()),
                segment_s: sentinel_dataset::rosbag::DEFAULT_SEGMENT_S,
            },
            &model.inputs,
        )?
        .samples;
        let mut all = Windows::empty(t, n_rec, n_ctx);
        let mut origin = Vec::new();
        for s in &samples {
            let w = model.windows_of(&s.frames)?;
            origin.extend((0..w.len()).map(|i| (s.id, i)));
            all.extend(&w);
        }
        Ok((all, origin))
    }
}
