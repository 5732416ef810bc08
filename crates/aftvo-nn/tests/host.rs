//! The decoder on the host (`aftvo_nn::host`) against burn's: the same poses from the same model
//! and windows, autoregressive (burn's cache) or in one pass (burn's forward), whatever the
//! model's options, padding and step counts.

use aftvo_nn::batch::batch;
use aftvo_nn::config::{AftConfig, Feedback, Prior, TimeEncoding};
use aftvo_nn::host::{FIXED_POINT_TOL, HostDecoder, StepWeights};
use aftvo_nn::reference::random_window;
use burn::nn::LinearConfig;
use burn::tensor::Device;

/// burn's backend RNG is global to the process: tests that seed it must not interleave.
static RNG_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn lock() -> std::sync::MutexGuard<'static, ()> {
    RNG_LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

fn cfg(d: usize, d_ff: usize, heads: usize, layers: usize) -> AftConfig {
    let mut c = AftConfig::small();
    c.model.d_model = d;
    c.model.d_ff = d_ff;
    c.model.n_heads = heads;
    c.model.encoder_layers = 1;
    c.model.decoder_layers = layers;
    c.model.dropout = 0.0;
    c.model.max_positions = 256;
    c.model.prior = Prior::None;
    c.model.feedback = Feedback::Outputs;
    c
}

/// Decodes three windows of different token and step counts (so that both are padded) with
/// burn's cache and on the host; returns the largest difference and the largest output.
fn compare(cfg: &AftConfig, seed: u64) -> (f32, f32) {
    compare_with(cfg, seed, StepWeights::F32)
}

/// [`compare`], the host's steps reading `weights`.
fn compare_with(cfg: &AftConfig, seed: u64, weights: StepWeights) -> (f32, f32) {
    compare_windows(cfg, seed, weights, &[(40, 12), (23, 7), (31, 12)])
}

/// [`compare_with`] on windows of these token and step counts.
fn compare_windows(
    cfg: &AftConfig,
    seed: u64,
    weights: StepWeights,
    sizes: &[(usize, usize)],
) -> (f32, f32) {
    let (diff, scale, ..) = compare_host(cfg, seed, sizes, 1.0, &|h| {
        let h = h.with_step_weights(weights);
        assert_eq!(h.step_weights(), weights);
        assert_eq!(h.half_step_weights(), weights == StepWeights::Half);
        h
    });
    (diff, scale)
}

/// [`compare_windows`] with the host decoder made by `tune` and the fed poses' embedding
/// weights scaled by `feedback`: the largest difference, the largest output, the host's
/// fixed-point passes, the steps they left to the decoding a step at a time and the share of the
/// feed-forward's second weights the steps of one row read ([`HostDecoder::
/// feed_forward_density`]).
fn compare_host(
    cfg: &AftConfig,
    seed: u64,
    sizes: &[(usize, usize)],
    feedback: f32,
    tune: &dyn Fn(HostDecoder) -> HostDecoder,
) -> (f32, f32, usize, usize, Option<f64>) {
    let device = Device::flex();
    device.seed(seed);
    let mut model = cfg.init(3, &device).with_target_norm(
        &[0.5, 0.0, 0.1, 0.0, 0.01, 0.02],
        &[0.3, 0.05, 0.1, 0.01, 0.02, 0.04],
    );
    if model.has_prior() {
        // The correction starts at zero (an untrained model is its prior): random weights,
        // so that the decoder's states reach the output.
        model.output = LinearConfig::new(cfg.model.d_model, 6).init(&device);
        model = model.with_residual_norm(&[0.0, 0.1, 0.0, 0.0, 0.0, 0.01], &[0.2; 6]);
    }
    model.target_embed.weight = model.target_embed.weight.map(|w| w * feedback);
    let dim = cfg.feature_dim();
    let mut rng = aftvo_core::rng::Rng::new(seed);
    let windows: Vec<_> = sizes
        .iter()
        .map(|&size| random_window(dim, size, (25_000, 5_000.0), 3, &mut rng))
        .collect();
    let b = batch(&windows, cfg, 3, &device);
    let burn: Vec<f32> = model.decode(&b, true).into_data().try_to_vec().unwrap();
    let host = HostDecoder::new(&model)
        .unwrap()
        .expect("a post-norm ReLU decoder runs on the host");
    let host = tune(host);
    let ours = host.decode(&model, &b).unwrap();
    assert_eq!(ours.len(), burn.len());
    let (diff, scale) = difference(&burn, &ours);
    (
        diff,
        scale,
        host.fixed_point_passes(),
        host.fixed_point_steps_left(),
        host.feed_forward_density(),
    )
}

/// The largest difference of `ours` from burn's outputs, and burn's largest output.
fn difference(burn: &[f32], ours: &[f32]) -> (f32, f32) {
    assert_eq!(ours.len(), burn.len());
    let diff = burn
        .iter()
        .zip(ours)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    (diff, burn.iter().map(|a| a.abs()).fold(0.0f32, f32::max))
}

#[test]
fn the_host_decodes_as_burns_cached_decoder() {
    let _guard = lock();
    // Tiny; several heads and layers with products split across threads (d_ff 1000: uneven
    // chunks); with a prior and without time encoding.
    let mut prior = cfg(32, 64, 4, 2);
    prior.model.prior = Prior::InverseVariance;
    let mut untimed = cfg(16, 32, 2, 1);
    untimed.model.time_encoding = TimeEncoding::None;
    // Without feedback every step is decoded in one pass (burn's forward, the padded steps
    // masked as keys).
    let mut one_pass = cfg(32, 200, 4, 2);
    one_pass.model.feedback = Feedback::None;
    let mut one_pass_prior = prior.clone();
    one_pass_prior.model.feedback = Feedback::None;
    // Wider than the windows are long: the one pass's cross-attention is reassociated
    // (`HostDecoder::reassociates`), with four heads and with one.
    let mut reassociated = cfg(64, 1000, 4, 3);
    reassociated.model.feedback = Feedback::None;
    let mut one_head = cfg(64, 128, 1, 2);
    one_head.model.feedback = Feedback::None;
    for (name, c) in [
        ("tiny", cfg(16, 32, 2, 2)),
        ("split", cfg(64, 1000, 4, 3)),
        ("prior", prior),
        ("untimed", untimed),
        ("one pass", one_pass),
        ("one pass with a prior", one_pass_prior),
        ("one pass, reassociated", reassociated),
        ("one pass, reassociated, one head", one_head),
    ] {
        let (diff, scale) = compare(&c, 5);
        eprintln!("{name}: max difference {diff:e}, outputs up to {scale}");
        assert!(scale > 0.05, "{name}: outputs all near zero ({scale})");
        assert!(
            diff < 1e-5 * scale.max(1.0),
            "{name}: host and burn differ by {diff} (outputs up to {scale})"
        );
    }
}

#[test]
fn one_window_steps_on_two_threads_as_burns_cached_decoder() {
    let _guard = lock();
    // One window's autoregressive steps run their one-row products on a `Team` of two threads
    // (in a pool of two, whatever the machine): the same poses as burn's, and as the rounding
    // allows with 8-bit step weights. Uneven output counts (d_ff 100, the 6 outputs of the head).
    // The feed-forward's second layers read only the rows of the ReLU's nonzero outputs (about
    // half of them, untrained), or, told to, all of them.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    for (weights, bound) in [(StepWeights::F32, 1e-5), (StepWeights::Int8, 3e-2)] {
        for c in [cfg(16, 100, 2, 2), cfg(64, 256, 4, 2)] {
            for dense in [false, true] {
                let (diff, scale, _, _, density) = pool.install(|| {
                    compare_host(&c, 7, &[(37, 11)], 1.0, &|h| {
                        let h = h.with_step_weights(weights);
                        if dense {
                            h.with_dense_feed_forward()
                        } else {
                            h
                        }
                    })
                });
                eprintln!(
                    "{weights:?}, d {}, dense {dense}: max difference {diff:e}, outputs up to \
                     {scale}, {density:?} of the feed-forward's second weights read",
                    c.model.d_model
                );
                let density = density.expect("steps of one row");
                match dense {
                    true => assert_eq!(density, 1.0),
                    false => assert!(density > 0.2 && density < 0.9, "{density}"),
                }
                assert!(scale > 0.05, "outputs all near zero ({scale})");
                assert!(
                    diff < bound * scale.max(1.0),
                    "{weights:?}: host and burn differ by {diff} (outputs up to {scale})"
                );
            }
        }
    }
}

#[test]
fn the_fixed_point_decodes_as_burns_cached_decoder() {
    let _guard = lock();
    // Every undecided step in one pass, fed the poses of the pass before, until each fed pose
    // is within the tolerance of the pose decoded for the step before it: burn's poses within
    // float rounding. Where the fed poses weigh little (their embedding's weights scaled by
    // 0.01) that takes a few passes for 11 or 12 steps; with untrained weights they weigh so
    // much that the passes' residuals fall too slowly, and after two passes the rest are decoded
    // a step at a time (one window in a pool of two: on a `Team`), as with tolerance zero.
    let mut prior = cfg(32, 64, 4, 2);
    prior.model.prior = Prior::InverseVariance;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let several: &[(usize, usize)] = &[(40, 12), (23, 7), (31, 12)];
    let one: &[(usize, usize)] = &[(37, 11)];
    for (name, c) in [
        ("tiny", cfg(16, 32, 2, 2)),
        ("split", cfg(64, 1000, 4, 3)),
        ("prior", prior),
    ] {
        for sizes in [several, one] {
            // Per case the passes allowed and whether steps are left to a step at a time.
            for (feedback, tol, passes_allowed, left) in [
                (0.01, FIXED_POINT_TOL, 2..=4, false),
                (0.01, 0.0, 2..=2, true),
                (1.0, FIXED_POINT_TOL, 2..=11, true),
                (1.0, 0.0, 2..=2, true),
            ] {
                let (diff, scale, passes, stepped, _) = pool.install(|| {
                    compare_host(&c, 5, sizes, feedback, &|h| {
                        // Not the default.
                        assert_eq!(h.fixed_point(), None);
                        let h = h.with_fixed_point(Some(tol));
                        assert_eq!(h.fixed_point(), Some(tol));
                        assert_eq!(
                            h.clone().with_step_weights(StepWeights::Int8).fixed_point(),
                            None,
                            "8-bit step weights: a step at a time"
                        );
                        h
                    })
                });
                eprintln!(
                    "{name}, {} windows, feedback × {feedback}, tolerance {tol:e}: max \
                     difference {diff:e}, outputs up to {scale}, {passes} passes, {stepped} \
                     steps left to a step at a time",
                    sizes.len()
                );
                assert_eq!(stepped > 0, left, "{name}: {stepped} steps left");
                assert!(scale > 0.05, "{name}: outputs all near zero ({scale})");
                assert!(
                    diff < 1e-5 * scale.max(1.0),
                    "{name}, tolerance {tol}: host and burn differ by {diff} (outputs up to {scale})"
                );
                assert!(
                    passes_allowed.contains(&passes),
                    "{name}, feedback × {feedback}, tolerance {tol}: {passes} passes"
                );
            }
        }
    }
    // Without feedback the one pass runs either way.
    let mut one_pass = cfg(32, 200, 4, 2);
    one_pass.model.feedback = Feedback::None;
    let (diff, scale, passes, ..) = compare_host(&one_pass, 5, several, 1.0, &|h| {
        let h = h.with_fixed_point(Some(FIXED_POINT_TOL));
        assert_eq!(h.fixed_point(), None, "no feedback: no fixed point");
        h
    });
    assert!(
        diff < 1e-5 * scale.max(1.0) && passes == 0,
        "{diff} {passes}"
    );
}

#[test]
fn a_guess_of_the_poses_starts_the_fixed_point_without_moving_them() {
    let _guard = lock();
    // A stream guesses a window's steps with the previous window's poses of the same steps
    // (`StreamFuser`). Guessed exactly, the first pass decides every step; guessed wrong, or
    // not at all (not a number), the passes find the same poses as burn's.
    let c = cfg(32, 64, 4, 2);
    let device = Device::flex();
    device.seed(5);
    let mut model = c.init(3, &device).with_target_norm(
        &[0.5, 0.0, 0.1, 0.0, 0.01, 0.02],
        &[0.3, 0.05, 0.1, 0.01, 0.02, 0.04],
    );
    // The fed poses weigh little: the fixed point converges without falling back.
    model.target_embed.weight = model.target_embed.weight.map(|w| w * 0.01);
    let mut rng = aftvo_core::rng::Rng::new(5);
    let windows: Vec<_> = [(40, 12), (23, 7), (31, 12)]
        .iter()
        .map(|&size| random_window(c.feature_dim(), size, (25_000, 5_000.0), 3, &mut rng))
        .collect();
    let b = batch(&windows, &c, 3, &device);
    let burn: Vec<f32> = model.decode(&b, true).into_data().try_to_vec().unwrap();
    let fresh = || {
        HostDecoder::new(&model)
            .unwrap()
            .expect("on the host")
            .with_fixed_point(Some(FIXED_POINT_TOL))
    };
    let unguessed = fresh();
    let first = unguessed.decode(&model, &b).unwrap();
    let wrong: Vec<f32> = first.iter().map(|v| v + 0.5).collect();
    let none = vec![f32::NAN; first.len()];
    let short = vec![0.0f32; 6];
    for (name, guess, passes) in [
        ("exact", &first, 1..=1),
        ("wrong", &wrong, 2..=6),
        (
            "none",
            &none,
            unguessed.fixed_point_passes()..=unguessed.fixed_point_passes(),
        ),
        (
            "of another shape (not read)",
            &short,
            unguessed.fixed_point_passes()..=unguessed.fixed_point_passes(),
        ),
    ] {
        let host = fresh();
        let ours = host.decode_guessed(&model, &b, Some(guess)).unwrap();
        let (diff, scale) = difference(&burn, &ours);
        eprintln!(
            "guess {name}: {} passes, max difference {diff:e}, outputs up to {scale}",
            host.fixed_point_passes()
        );
        assert!(diff < 1e-5 * scale.max(1.0), "{name}: {diff} from burn's");
        assert!(
            passes.contains(&host.fixed_point_passes()),
            "{name}: {} passes",
            host.fixed_point_passes()
        );
        assert_eq!(host.fixed_point_steps_left(), 0, "{name}");
    }
}

#[test]
fn the_host_encodes_as_burn() {
    let _guard = lock();
    let device = Device::flex();
    // Two layers, four heads, three windows of different lengths (padded): 94 tokens in all
    // (the products over the panels), and 400 (`gemm`'s, from 384 rows).
    for (sizes, spacing) in [
        ([(40, 12), (23, 7), (31, 12)], 25_000),
        ([(150, 5), (130, 5), (120, 5)], 10_000),
    ] {
        let mut c = cfg(32, 96, 4, 1);
        c.model.encoder_layers = 2;
        device.seed(11);
        let model = c.init(3, &device);
        let mut rng = aftvo_core::rng::Rng::new(11);
        let windows =
            sizes.map(|size| random_window(c.feature_dim(), size, (spacing, 5_000.0), 3, &mut rng));
        let b = batch(&windows, &c, 3, &device);
        let host = HostDecoder::new(&model)
            .unwrap()
            .expect("a post-norm ReLU model runs on the host");
        assert!(host.encodes(), "a post-norm ReLU encoder runs on the host");
        let memory = host.memory(&model, &b).unwrap();
        let [_, n, d] = model.encode(&b).dims();
        let burn: Vec<f32> = model.encode(&b).into_data().try_to_vec().unwrap();
        let pad: Vec<bool> = b.token_pad.clone().into_data().try_to_vec().unwrap();
        assert_eq!(memory.spans().len(), windows.len());
        let (mut diff, mut scale) = (0.0f32, 0.0f32);
        for (w, span) in memory.spans().iter().enumerate() {
            let tokens: Vec<usize> = (0..n).filter(|&t| !pad[w * n + t]).collect();
            assert_eq!(
                tokens.len(),
                windows[w].features.len(),
                "window {w}'s tokens"
            );
            assert_eq!(span.len(), tokens.len(), "window {w}'s rows");
            for (row, &t) in span.clone().zip(&tokens) {
                let ours = &memory.rows()[row * d..(row + 1) * d];
                let theirs = &burn[(w * n + t) * d..(w * n + t + 1) * d];
                for (a, b) in ours.iter().zip(theirs) {
                    diff = diff.max((a - b).abs());
                    scale = scale.max(b.abs());
                }
            }
        }
        eprintln!(
            "{} tokens: max difference {diff:e}, memory up to {scale}",
            memory.rows().len() / d
        );
        assert!(scale > 0.5, "the memory is all near zero ({scale})");
        assert!(
            diff < 1e-5 * scale,
            "host and burn encode {diff} apart (memory up to {scale})"
        );
    }
}

#[test]
fn half_precision_step_weights_move_the_poses_by_their_rounding() {
    reduced_step_weights_move_the_poses_by_their_rounding(StepWeights::Half, 2e-3);
}

#[test]
fn int8_step_weights_move_the_poses_by_their_rounding() {
    // Each weight within 1/254 of its output's largest magnitude (against 2⁻¹¹ of itself in
    // half precision): a bound 15× the half-precision one (the tiny model, 16 weights per
    // output, moves by 2.0e-2 on outputs up to 1.03; d 64 by 5.9e-3 on 0.32).
    reduced_step_weights_move_the_poses_by_their_rounding(StepWeights::Int8, 3e-2);
}

#[test]
fn int16_step_weights_move_the_poses_by_their_rounding() {
    // Each weight and each row within 1/65534 of its largest magnitude: far less than half
    // precision's 2⁻¹¹ of each weight (the bound a twentieth of its).
    reduced_step_weights_move_the_poses_by_their_rounding(StepWeights::Int16, 1e-4);
}

/// Autoregressive (the steps read the reduced weights) at two sizes, the poses within `bound`
/// (relative to the outputs' size) of burn's and moved; the one pass (36 rows: products on
/// the f32 weights) unchanged.
fn reduced_step_weights_move_the_poses_by_their_rounding(weights: StepWeights, bound: f32) {
    let _guard = lock();
    let mut one_pass = cfg(32, 200, 4, 2);
    one_pass.model.feedback = Feedback::None;
    for (name, c, moves) in [
        ("tiny", cfg(16, 32, 2, 2), true),
        ("split", cfg(64, 1000, 4, 3), true),
        ("one pass", one_pass, false),
    ] {
        let (exact, _) = compare(&c, 5);
        let (diff, scale) = compare_with(&c, 5, weights);
        eprintln!(
            "{name}, {weights:?} step weights: max difference {diff:e} (f32: {exact:e}), outputs up to {scale}"
        );
        assert!(scale > 0.05, "{name}: outputs all near zero ({scale})");
        assert!(
            diff < bound * scale.max(1.0),
            "{name}: {weights:?} weights moved the poses by {diff} (outputs up to {scale})"
        );
        if moves {
            assert!(
                diff > exact,
                "{name}: the {weights:?} weights changed nothing"
            );
        } else {
            assert_eq!(diff, exact, "{name}: the one pass should not read them");
        }
    }
}

#[test]
fn the_host_decodes_on_flex() {
    let _guard = lock();
    let model = cfg(16, 32, 2, 1).init(3, &Device::flex());
    assert!(
        HostDecoder::for_device(&model, &Device::flex())
            .unwrap()
            .is_some()
    );
}
