//! The mixture density head's read-outs against values worked out by hand: the raw layout
//! (`docs/model.md`: logits, interleaved means, log sigmas, raw correlations), the softmax
//! weights, the density (through the covariance matrix, a route the code does not take), the
//! `max_weight` and `mode` choices, the training log-likelihood at a point, and the pixel <->
//! normalized mapping (`px_to_norm`: pixel 0 is the left edge of the image, `width` its right
//! edge).

use candle_core::{Device, Tensor};
use gazeline_nn::config::GazeReadout;
use gazeline_nn::mdn::{log_likelihood, norm_to_px, px_to_norm, Mixture};

/// One component, in the units a reader thinks in.
struct Component {
    weight: f64,
    mean: [f64; 2],
    sigma: [f64; 2],
    rho: f64,
}

/// The 6K raw numbers for `components`, packed by the documented layout: `[0, K)` logits,
/// `[K, 3K)` means (x_0, y_0, x_1, y_1, ...), `[3K, 5K)` log sigmas in the same order,
/// `[5K, 6K)` atanh(rho).
fn raw(components: &[Component]) -> Vec<f32> {
    let k = components.len();
    let mut out = vec![0.0f32; 6 * k];
    for (i, c) in components.iter().enumerate() {
        // log(weight) is a valid logit: the softmax of log-weights that sum to 1 is the weights.
        out[i] = c.weight.ln() as f32;
        out[k + 2 * i] = c.mean[0] as f32;
        out[k + 2 * i + 1] = c.mean[1] as f32;
        out[3 * k + 2 * i] = c.sigma[0].ln() as f32;
        out[3 * k + 2 * i + 1] = c.sigma[1].ln() as f32;
        out[5 * k + i] = c.rho.atanh() as f32;
    }
    out
}

/// The mixture density at `p` through each component's covariance matrix
/// `[[sx^2, rho sx sy], [rho sx sy, sy^2]]`: `exp(-d' S^-1 d / 2) / (2 pi sqrt(det S))`.
fn density_by_covariance(components: &[Component], p: [f64; 2]) -> f64 {
    components
        .iter()
        .map(|c| {
            let [sx, sy] = c.sigma;
            let (a, b, d) = (sx * sx, c.rho * sx * sy, sy * sy);
            let det = a * d - b * b;
            let (dx, dy) = (p[0] - c.mean[0], p[1] - c.mean[1]);
            // S^-1 = [[d, -b], [-b, a]] / det.
            let quad = (d * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det;
            c.weight * (-0.5 * quad).exp() / (2.0 * std::f64::consts::PI * det.sqrt())
        })
        .sum()
}

/// A heavy broad component and a light narrow, correlated one: the read-outs disagree.
/// Peak heights by hand (the other component adds < 1e-5 at each mean, 5 sigmas away or more):
/// comp 0: 0.6 / (2 pi * 0.2 * 0.2) = 2.387; comp 1: 0.4 / (2 pi * 0.1 * 0.1 * 0.6) = 10.61,
/// where 0.6 = sqrt(1 - 0.8^2).
fn heavy_broad_and_light_sharp() -> Vec<Component> {
    vec![
        Component {
            weight: 0.6,
            mean: [-0.5, 0.0],
            sigma: [0.2, 0.2],
            rho: 0.0,
        },
        Component {
            weight: 0.4,
            mean: [0.5, 0.25],
            sigma: [0.1, 0.1],
            rho: 0.8,
        },
    ]
}

#[test]
fn weights_means_sigmas_and_rho_come_from_their_documented_slots() {
    let comps = heavy_broad_and_light_sharp();
    let m = Mixture::from_raw(&raw(&comps), 2);
    // softmax(ln 0.6, ln 0.4) = (0.6, 0.4): the weights sum to 1 already.
    for (got, want) in m.weights.iter().zip([0.6, 0.4]) {
        assert!((*got as f64 - want).abs() < 1e-6, "{:?}", m.weights);
    }
    assert_eq!(m.means, vec![[-0.5, 0.0], [0.5, 0.25]]);
    for (got, want) in m.sigmas.iter().zip([[0.2, 0.2], [0.1, 0.1]]) {
        assert!((got[0] as f64 - want[0]).abs() < 1e-6 && (got[1] as f64 - want[1]).abs() < 1e-6);
    }
    // tanh(atanh(0.8)) = 0.8.
    assert!(
        (m.rho[1] - 0.8).abs() < 1e-6 && m.rho[0] == 0.0,
        "{:?}",
        m.rho
    );
    // Logits shifted by a constant give the same weights (softmax is shift-invariant).
    let mut shifted = raw(&comps);
    shifted[0] += 50.0;
    shifted[1] += 50.0;
    let m2 = Mixture::from_raw(&shifted, 2);
    for (a, b) in m.weights.iter().zip(&m2.weights) {
        assert!((a - b).abs() < 1e-6);
    }
}

#[test]
fn the_density_equals_the_covariance_form_at_off_mean_points() {
    let comps = heavy_broad_and_light_sharp();
    let m = Mixture::from_raw(&raw(&comps), 2);
    // Off-mean points where the correlation term matters (dx, dy of both signs).
    for p in [
        [0.55, 0.32],
        [0.45, 0.3],
        [-0.3, 0.1],
        [0.0, 0.0],
        [0.6, 0.15],
    ] {
        let want = density_by_covariance(&comps, p);
        let got = m.density([p[0] as f32, p[1] as f32]);
        assert!(
            (got - want).abs() <= 1e-4 * want.max(1e-3),
            "density at {p:?}: {got}, covariance form {want}"
        );
    }
    // The peak heights worked out above.
    assert!((m.density([-0.5, 0.0]) - 2.387).abs() < 1e-3);
    assert!((m.density([0.5, 0.25]) - 10.61).abs() < 1e-2);
}

#[test]
fn max_weight_and_mode_pick_the_components_worked_out_by_hand() {
    let comps = heavy_broad_and_light_sharp();
    let m = Mixture::from_raw(&raw(&comps), 2);
    // max_weight: component 0 (weight 0.6 > 0.4).
    assert_eq!(m.readout(GazeReadout::MaxWeight), [-0.5, 0.0]);
    // mode: component 1 (peak 10.61 > 2.387, above).
    assert_eq!(m.readout(GazeReadout::Mode), [0.5, 0.25]);

    // Equal weights and sigmas; only the correlation differs: the correlated component's peak
    // is 1 / sqrt(1 - 0.6^2) = 1.25 times higher, so the mode is there, whichever slot it is in.
    for correlated_first in [true, false] {
        let plain = Component {
            weight: 0.5,
            mean: [-0.4, -0.4],
            sigma: [0.1, 0.1],
            rho: 0.0,
        };
        let correlated = Component {
            weight: 0.5,
            mean: [0.4, 0.4],
            sigma: [0.1, 0.1],
            rho: -0.6,
        };
        let comps = if correlated_first {
            vec![correlated, plain]
        } else {
            vec![plain, correlated]
        };
        let m = Mixture::from_raw(&raw(&comps), 2);
        assert_eq!(
            m.readout(GazeReadout::Mode),
            [0.4, 0.4],
            "{correlated_first}"
        );
    }

    // A tie in weight goes to the lower index, as torch.argmax does.
    let tie: Vec<Component> = [[0.3, -0.2], [-0.7, 0.6], [0.1, 0.9]]
        .into_iter()
        .map(|mean| Component {
            weight: 1.0 / 3.0,
            mean,
            sigma: [0.2, 0.3],
            rho: 0.1,
        })
        .collect();
    let m = Mixture::from_raw(&raw(&tie), 3);
    assert_eq!(m.readout(GazeReadout::MaxWeight), [0.3, -0.2]);
}

#[test]
fn the_training_log_likelihood_is_the_log_of_the_density() {
    // The loss trains the same mixture the read-outs read: log p(target) by the covariance
    // form, for a target off both means.
    let comps = heavy_broad_and_light_sharp();
    let target = [0.52, 0.31];
    let want = density_by_covariance(&comps, target).ln();
    let raw = Tensor::from_vec(raw(&comps), (1, 1, 12), &Device::Cpu).unwrap();
    let t = Tensor::from_vec(
        vec![target[0] as f32, target[1] as f32],
        (1, 1, 2),
        &Device::Cpu,
    )
    .unwrap();
    let got = log_likelihood(&raw, &t, 2)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap()[0] as f64;
    assert!(
        (got - want).abs() < 1e-4,
        "log-likelihood {got}, by hand {want}"
    );
}

#[test]
fn px_to_norm_maps_the_image_edges_to_minus_one_and_one() {
    // A 320 x 240 frame: the left/top edge is -1, the right/bottom edge +1, the centre 0, and
    // a quarter of the width is -0.5 (2 * 80 / 320 - 1), three quarters of the height +0.5.
    let (w, h) = (320, 240);
    assert_eq!(px_to_norm([0.0, 0.0], w, h), [-1.0, -1.0]);
    assert_eq!(px_to_norm([320.0, 240.0], w, h), [1.0, 1.0]);
    assert_eq!(px_to_norm([160.0, 120.0], w, h), [0.0, 0.0]);
    assert_eq!(px_to_norm([80.0, 180.0], w, h), [-0.5, 0.5]);
    // The centre of the top-left pixel is half a pixel in: -1 + 1 / 320 across, -1 + 1 / 240 down.
    let c = px_to_norm([0.5, 0.5], w, h);
    assert!(
        (c[0] - (-1.0 + 1.0 / 320.0)).abs() < 1e-7 && (c[1] - (-1.0 + 1.0 / 240.0)).abs() < 1e-7
    );
    // norm_to_px undoes it (the read-out is turned back into pixels with it).
    for p in [[0.0, 0.0], [17.25, 203.5], [319.0, 1.0]] {
        let back = norm_to_px(px_to_norm(p, w, h), w, h);
        assert!(
            (back[0] - p[0]).abs() < 1e-4 && (back[1] - p[1]).abs() < 1e-4,
            "{p:?} -> {back:?}"
        );
    }
}
