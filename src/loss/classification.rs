//! Classification (`pretrain`): cross-entropy with label smoothing (PyTorch's
//! `CrossEntropyLoss(label_smoothing=ε)`, timm's `LabelSmoothingCrossEntropy`) and top-k hits.

use burn::tensor::activation::log_softmax;
use burn::tensor::{Tensor, TensorData};

/// The mean over the batch of `-Σ_k q_k log p_k`, with `p = softmax(logits)` and the target
/// `q = (1 - ε) onehot(label) + ε / K`. `logits` `[B, K]`, `labels` in `0..K`; `[1]`.
pub fn cross_entropy(logits: Tensor<2>, labels: &[usize], smoothing: f64) -> Tensor<1> {
    let [b, k] = logits.dims();
    assert_eq!(labels.len(), b, "one label per row of logits");
    let (on, off) = ((1.0 - smoothing + smoothing / k as f64) as f32, (smoothing / k as f64) as f32);
    let mut q = vec![off; b * k];
    for (i, &l) in labels.iter().enumerate() {
        assert!(l < k, "label {l} outside 0..{k}");
        q[i * k + l] = on;
    }
    let q = Tensor::<2>::from_data(TensorData::new(q, [b, k]), &logits.device());
    (log_softmax(logits, 1) * q).sum_dim(1).mean().neg()
}

/// For each `k` of `ks`, how many rows of `logits` (`[B, K]` row-major, `B = labels.len()`)
/// rank their label among their `k` highest scores (ties broken towards the lower index, as
/// `torch.topk` on a CPU).
pub fn top_k_hits(logits: &[f32], labels: &[usize], ks: &[usize]) -> Vec<usize> {
    let classes = logits.len() / labels.len().max(1);
    let mut hits = vec![0; ks.len()];
    for (row, &label) in logits.chunks_exact(classes).zip(labels) {
        let score = row[label];
        // The label's rank: classes scoring higher, or equal at a lower index.
        let rank = row.iter().enumerate().filter(|&(j, &s)| s > score || (s == score && j < label)).count();
        for (h, &k) in hits.iter_mut().zip(ks) {
            *h += usize::from(rank < k);
        }
    }
    hits
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    #[test]
    fn smoothed_cross_entropy_matches_the_formula() {
        let logits = [[2.0f32, 0.5, -1.0], [0.0, 0.0, 3.0]];
        let labels = [0usize, 1];
        let t = Tensor::<2>::from_data(TensorData::new(logits.concat(), [2, 3]), &Device::flex());
        let got = cross_entropy(t, &labels, 0.1).into_data().try_to_vec::<f32>().unwrap()[0] as f64;
        let mut want = 0.0;
        for (row, &l) in logits.iter().zip(&labels) {
            let lse = row.iter().map(|&v| (v as f64).exp()).sum::<f64>().ln();
            let logp: Vec<f64> = row.iter().map(|&v| v as f64 - lse).collect();
            want += -(0.9 * logp[l] + 0.1 / 3.0 * logp.iter().sum::<f64>());
        }
        assert!((got - want / 2.0).abs() < 1e-5, "{got} vs {}", want / 2.0);
    }

    #[test]
    fn top_k_counts_ranks() {
        let logits = [0.1f32, 0.7, 0.2, /* */ 0.5, 0.5, 0.0, /* */ 0.3, 0.3, 0.4];
        // Row 0: label 2 ranks 2nd; row 1: label 1 ties with 0, ranks 2nd; row 2: label 2 1st.
        assert_eq!(top_k_hits(&logits, &[2, 1, 2], &[1, 2, 3]), vec![1, 3, 3]);
    }
}
