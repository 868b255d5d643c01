//! The thesis's encoder + MLP: a 200 → 32 → 200 autoencoder (LeakyReLU α = 0.3 on the
//! code, mean absolute error, Adam, early stopping) whose encoder half gives 32
//! features, then an MLP 32 → hidden (ReLU) → 4 classes (noise, LP, PY, PD) trained
//! with cross-entropy on frozen codes.
//!
//! Training runs on `candle` (CPU). Weights are initialised from a seeded RNG here,
//! not by candle (whose CPU RNG cannot be seeded), so a model is reproducible from its
//! data and seed. Early stopping watches a held-out share of the windows and keeps the
//! best epoch's weights. Inference is [`MlpSorter`]: plain loops over the exported
//! weights, no allocation.

use candle_core::{Device, Tensor, Var};
use candle_nn::{AdamW, Linear, Module, Optimizer, ParamsAdamW};
use hybrot_algo::Label;
use rand::rngs::SmallRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};

use crate::frontend::WindowSet;
use crate::model::Dense;
use crate::SortError;

/// Number of classes (noise, LP, PY, PD, as [`Label`] numbers them).
pub const CLASSES: usize = 4;

/// Training settings; the defaults are the thesis's architecture with a patience
/// short enough for a CPU.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MlpOptions {
    pub code: usize,
    pub hidden: usize,
    pub leaky_relu_slope: f32,
    pub learning_rate: f64,
    pub batch: usize,
    pub max_epochs: usize,
    /// Epochs without a better validation loss before stopping (thesis: 100).
    pub patience: usize,
    /// Share of windows held out for early stopping.
    pub validation_share: f64,
    pub seed: u64,
}

impl Default for MlpOptions {
    fn default() -> Self {
        Self {
            code: 32,
            hidden: 32,
            leaky_relu_slope: 0.3,
            learning_rate: 1e-3,
            batch: 128,
            max_epochs: 200,
            patience: 15,
            validation_share: 0.2,
            seed: 1,
        }
    }
}

/// One finished epoch, for progress display.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochReport {
    /// "autoencoder" or "classifier".
    pub phase: &'static str,
    pub epoch: usize,
    pub max_epochs: usize,
    pub train_loss: f64,
    pub validation_loss: f64,
}

/// The trained network as exportable layers, plus what training saw.
#[derive(Debug, Clone)]
pub struct MlpFit {
    pub encoder: Dense,
    pub hidden: Dense,
    pub output: Dense,
    pub autoencoder_epochs: usize,
    pub classifier_epochs: usize,
    /// Best validation MAE of the autoencoder (z units).
    pub reconstruction_mae: f64,
    /// Share of held-out windows the classifier labels as their label says.
    pub validation_accuracy: f64,
}

fn layer(
    inputs: usize,
    outputs: usize,
    rng: &mut SmallRng,
    dev: &Device,
) -> Result<(Var, Var), SortError> {
    // Uniform weights of variance 1/fan_in (unit gain), biases within ±1/√fan_in.
    let bound = (1.0 / inputs as f64).sqrt() as f32;
    let w: Vec<f32> = (0..inputs * outputs)
        .map(|_| rng.random_range(-bound..bound) * 3f32.sqrt())
        .collect();
    let b: Vec<f32> = (0..outputs)
        .map(|_| rng.random_range(-bound..bound))
        .collect();
    Ok((
        Var::from_tensor(&Tensor::from_vec(w, (outputs, inputs), dev)?)?,
        Var::from_tensor(&Tensor::from_vec(b, outputs, dev)?)?,
    ))
}

fn linear(vars: &(Var, Var)) -> Linear {
    Linear::new(vars.0.as_tensor().clone(), Some(vars.1.as_tensor().clone()))
}

fn export(vars: &(Var, Var)) -> Result<Dense, SortError> {
    let (outputs, inputs) = vars.0.as_tensor().dims2()?;
    Ok(Dense {
        inputs,
        outputs,
        weights: vars.0.as_tensor().flatten_all()?.to_vec1::<f32>()?,
        bias: vars.1.as_tensor().to_vec1::<f32>()?,
    })
}

fn rows(data: &[f32], width: usize, idx: &[usize], dev: &Device) -> Result<Tensor, SortError> {
    let mut buf = Vec::with_capacity(idx.len() * width);
    for &i in idx {
        buf.extend_from_slice(&data[i * width..(i + 1) * width]);
    }
    Ok(Tensor::from_vec(buf, (idx.len(), width), dev)?)
}

/// Runs `epochs` of minibatch training with early stopping. `loss(batch_idx)` builds
/// the loss of a batch; `snapshot` copies the current weights when validation improves.
// Both phases share this loop; bundling its inputs into a struct would only move
// the same nine names one level down.
#[allow(clippy::too_many_arguments)]
fn train_loop(
    phase: &'static str,
    opts: &MlpOptions,
    train_idx: &[usize],
    val_idx: &[usize],
    rng: &mut SmallRng,
    opt: &mut AdamW,
    loss: &dyn Fn(&[usize]) -> Result<Tensor, SortError>,
    snapshot: &mut dyn FnMut() -> Result<(), SortError>,
    progress: &mut dyn FnMut(&EpochReport),
) -> Result<(usize, f64), SortError> {
    let mut order = train_idx.to_vec();
    let mut best = f64::INFINITY;
    let mut since_best = 0;
    let mut epochs = 0;
    for epoch in 1..=opts.max_epochs {
        order.shuffle(rng);
        let mut sum = 0.0;
        let mut batches = 0usize;
        for batch in order.chunks(opts.batch.max(1)) {
            let l = loss(batch)?;
            opt.backward_step(&l)?;
            sum += f64::from(l.to_scalar::<f32>()?);
            batches += 1;
        }
        let val = f64::from(loss(val_idx)?.to_scalar::<f32>()?);
        epochs = epoch;
        progress(&EpochReport {
            phase,
            epoch,
            max_epochs: opts.max_epochs,
            train_loss: sum / batches.max(1) as f64,
            validation_loss: val,
        });
        if val < best {
            best = val;
            since_best = 0;
            snapshot()?;
        } else {
            since_best += 1;
            if since_best >= opts.patience {
                break;
            }
        }
    }
    Ok((epochs, best))
}

/// Trains the autoencoder on every window, then the classifier on `labels`.
pub fn train(
    windows: &WindowSet,
    labels: &[Label],
    opts: &MlpOptions,
    progress: &mut dyn FnMut(&EpochReport),
) -> Result<MlpFit, SortError> {
    let n = windows.len();
    let width = windows.window_len;
    if labels.len() != n {
        return Err(SortError::data(format!(
            "{} labels for {n} windows",
            labels.len()
        )));
    }
    if n < 50 {
        return Err(SortError::data(format!(
            "{n} windows are too few to train on (need 50)"
        )));
    }
    if opts.code == 0 || opts.hidden == 0 || opts.batch == 0 || opts.max_epochs == 0 {
        return Err(SortError::data(
            "code, hidden, batch and max_epochs must be positive",
        ));
    }
    if !(0.05..=0.5).contains(&opts.validation_share) {
        return Err(SortError::data(
            "validation_share must be within 0.05..=0.5",
        ));
    }
    let dev = Device::Cpu;
    let mut rng = SmallRng::seed_from_u64(opts.seed);
    let mut idx: Vec<usize> = (0..n).collect();
    idx.shuffle(&mut rng);
    let n_val = ((n as f64) * opts.validation_share).round().max(1.0) as usize;
    let (val_idx, train_idx) = idx.split_at(n_val);
    let slope = f64::from(opts.leaky_relu_slope);
    let data = &windows.values;

    // Autoencoder.
    let enc = layer(width, opts.code, &mut rng, &dev)?;
    let dec = layer(opts.code, width, &mut rng, &dev)?;
    let params = ParamsAdamW {
        lr: opts.learning_rate,
        weight_decay: 0.0,
        ..ParamsAdamW::default()
    };
    let mut opt = AdamW::new(
        vec![enc.0.clone(), enc.1.clone(), dec.0.clone(), dec.1.clone()],
        params.clone(),
    )?;
    let (enc_l, dec_l) = (linear(&enc), linear(&dec));
    let ae_loss = |b: &[usize]| -> Result<Tensor, SortError> {
        let x = rows(data, width, b, &dev)?;
        let code = candle_nn::ops::leaky_relu(&enc_l.forward(&x)?, slope)?;
        Ok((dec_l.forward(&code)? - &x)?.abs()?.mean_all()?)
    };
    let mut best_encoder = export(&enc)?;
    let (ae_epochs, mae) = train_loop(
        "autoencoder",
        opts,
        train_idx,
        val_idx,
        &mut rng,
        &mut opt,
        &ae_loss,
        &mut || {
            best_encoder = export(&enc)?;
            Ok(())
        },
        progress,
    )?;

    // Frozen codes of every window from the best encoder.
    let enc_best = Linear::new(
        Tensor::from_vec(best_encoder.weights.clone(), (opts.code, width), &dev)?,
        Some(Tensor::from_vec(
            best_encoder.bias.clone(),
            opts.code,
            &dev,
        )?),
    );
    let all = Tensor::from_slice(data, (n, width), &dev)?;
    let codes_t = candle_nn::ops::leaky_relu(&enc_best.forward(&all)?, slope)?;
    let codes: Vec<f32> = codes_t.flatten_all()?.to_vec1::<f32>()?;
    let targets: Vec<u32> = labels.iter().map(|l| u32::from(l.as_u8())).collect();

    // Classifier.
    let hid = layer(opts.code, opts.hidden, &mut rng, &dev)?;
    let out = layer(opts.hidden, CLASSES, &mut rng, &dev)?;
    let mut opt = AdamW::new(
        vec![hid.0.clone(), hid.1.clone(), out.0.clone(), out.1.clone()],
        params,
    )?;
    let (hid_l, out_l) = (linear(&hid), linear(&out));
    let logits = |b: &[usize]| -> Result<Tensor, SortError> {
        let x = rows(&codes, opts.code, b, &dev)?;
        Ok(out_l.forward(&hid_l.forward(&x)?.relu()?)?)
    };
    let target = |b: &[usize]| -> Result<Tensor, SortError> {
        let t: Vec<u32> = b.iter().map(|&i| targets[i]).collect();
        Ok(Tensor::from_vec(t, b.len(), &dev)?)
    };
    let ce_loss = |b: &[usize]| -> Result<Tensor, SortError> {
        Ok(candle_nn::loss::cross_entropy(&logits(b)?, &target(b)?)?)
    };
    let mut best = (export(&hid)?, export(&out)?);
    let (cls_epochs, _) = train_loop(
        "classifier",
        opts,
        train_idx,
        val_idx,
        &mut rng,
        &mut opt,
        &ce_loss,
        &mut || {
            best = (export(&hid)?, export(&out)?);
            Ok(())
        },
        progress,
    )?;
    let (hidden, output) = best;
    let mut sorter = MlpSorter::new(
        opts.leaky_relu_slope,
        best_encoder.clone(),
        hidden.clone(),
        output.clone(),
    )?;
    let correct = val_idx
        .iter()
        .filter(|&&i| sorter.class(windows.window(i)) == labels[i].as_u8() as usize)
        .count();
    Ok(MlpFit {
        encoder: best_encoder,
        hidden,
        output,
        autoencoder_epochs: ae_epochs,
        classifier_epochs: cls_epochs,
        reconstruction_mae: mae,
        validation_accuracy: correct as f64 / val_idx.len().max(1) as f64,
    })
}

/// The network's forward pass over plain arrays; buffers are sized once.
#[derive(Debug, Clone)]
pub struct MlpSorter {
    slope: f32,
    encoder: Dense,
    hidden: Dense,
    output: Dense,
    code: Vec<f32>,
    hid: Vec<f32>,
    logits: Vec<f32>,
}

fn dense_forward(layer: &Dense, x: &[f32], y: &mut [f32]) {
    for (o, (row, b)) in y
        .iter_mut()
        .zip(layer.weights.chunks_exact(layer.inputs).zip(&layer.bias))
    {
        *o = b + row.iter().zip(x).map(|(w, v)| w * v).sum::<f32>();
    }
}

impl MlpSorter {
    pub fn new(
        slope: f32,
        encoder: Dense,
        hidden: Dense,
        output: Dense,
    ) -> Result<Self, SortError> {
        if hidden.inputs != encoder.outputs || output.inputs != hidden.outputs {
            return Err(SortError::data("layer shapes do not chain"));
        }
        Ok(Self {
            slope,
            code: vec![0.0; encoder.outputs],
            hid: vec![0.0; hidden.outputs],
            logits: vec![0.0; output.outputs],
            encoder,
            hidden,
            output,
        })
    }

    pub fn window_len(&self) -> usize {
        self.encoder.inputs
    }

    /// Index of the largest logit for `window` (which must be `window_len` long;
    /// a shorter one is zero-padded by the dot products' zip).
    pub fn class(&mut self, window: &[f32]) -> usize {
        dense_forward(&self.encoder, window, &mut self.code);
        for c in &mut self.code {
            if *c < 0.0 {
                *c *= self.slope;
            }
        }
        dense_forward(&self.hidden, &self.code, &mut self.hid);
        for h in &mut self.hid {
            *h = h.max(0.0);
        }
        dense_forward(&self.output, &self.hid, &mut self.logits);
        let mut best = (0usize, f32::NEG_INFINITY);
        for (i, &l) in self.logits.iter().enumerate() {
            if l > best.1 {
                best = (i, l);
            }
        }
        best.0
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    /// Windows of three shapes plus noise, each labelled.
    fn toy(n: usize, seed: u64) -> (WindowSet, Vec<Label>) {
        let mut rng = SmallRng::seed_from_u64(seed);
        let len = 40;
        let mut w = WindowSet {
            window_len: len,
            ..WindowSet::default()
        };
        let mut labels = Vec::new();
        for i in 0..n {
            let label = Label::from_u8((i % 4) as u8).unwrap();
            let (amp, width) = match label {
                Label::Noise => (0.0, 1.0),
                Label::Lp => (8.0, 2.0),
                Label::Py => (2.0, 4.0),
                Label::Pd => (4.0, 1.0),
            };
            for t in 0..len {
                let d = (t as f32 - 20.0) / width;
                w.values
                    .push(amp * (-d * d).exp() + rng.random_range(-0.3f32..0.3));
            }
            w.peak_samples.push(i as u64 * 100);
            w.end_samples.push(i as u64 * 100 + 20);
            labels.push(label);
        }
        (w, labels)
    }

    #[test]
    fn learns_separable_shapes_and_inference_matches_training() {
        let (w, labels) = toy(400, 1);
        let opts = MlpOptions {
            max_epochs: 60,
            patience: 10,
            batch: 32,
            learning_rate: 3e-3,
            ..MlpOptions::default()
        };
        let mut epochs = 0;
        let fit = train(&w, &labels, &opts, &mut |_| epochs += 1).unwrap();
        assert!(epochs >= 2);
        assert!(
            fit.validation_accuracy > 0.95,
            "{}",
            fit.validation_accuracy
        );
        assert_eq!((fit.encoder.inputs, fit.encoder.outputs), (40, 32));
        // New windows from another seed.
        let (test, test_labels) = toy(200, 2);
        let mut s = MlpSorter::new(0.3, fit.encoder, fit.hidden, fit.output).unwrap();
        let right = (0..test.len())
            .filter(|&i| s.class(test.window(i)) == test_labels[i].as_u8() as usize)
            .count();
        assert!(right as f64 / 200.0 > 0.95, "{right}");
    }

    #[test]
    fn refuses_bad_inputs() {
        let (w, labels) = toy(40, 1);
        assert!(train(&w, &labels, &MlpOptions::default(), &mut |_| {}).is_err());
        let (w, labels) = toy(100, 1);
        assert!(train(&w, &labels[..99], &MlpOptions::default(), &mut |_| {}).is_err());
    }

    #[test]
    fn forward_pass_by_hand() {
        let d = |i, o, w: Vec<f32>, b: Vec<f32>| Dense {
            inputs: i,
            outputs: o,
            weights: w,
            bias: b,
        };
        // code = leaky([x0 - x1]) ; hidden = relu(code) ; logits = [h, -h, 0.5, 0]
        let mut s = MlpSorter::new(
            0.5,
            d(2, 1, vec![1.0, -1.0], vec![0.0]),
            d(1, 1, vec![1.0], vec![0.0]),
            d(1, 4, vec![1.0, -1.0, 0.0, 0.0], vec![0.0, 0.0, 0.5, 0.0]),
        )
        .unwrap();
        assert_eq!(s.class(&[3.0, 1.0]), 0); // h = 2 > 0.5
        assert_eq!(s.class(&[1.0, 1.2]), 2); // code −0.1 → −0.05, relu 0, the bias wins
    }
}
