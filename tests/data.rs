//! The data pipeline: segment boundaries under both split modes, the s_{t+H} / return / done
//! off-by-one cases, gather, statistics, validation errors, and the D4RL HDF5 reader/writer.

use std::path::Path;

use candle_core::Device;
use diar::data::d4rl::{hdf5, read_d4rl, write_d4rl};
use diar::data::{DataError, Dataset, STD_FLOOR, SegmentIndex, SplitMode, Statistics, trajectories};

/// Deterministic pseudo-random numbers (splitmix64), so tests need no RNG crate.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [-1, 1).
    fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 23) as f32 - 1.0
    }
    fn chance(&mut self, p: f64) -> bool {
        ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64) < p
    }
}

/// A dataset whose values encode their step: s_t = [t, 100 + t], a_t = [1000 + t], r_t = t + 1.
fn coded(n: usize, terminals_at: &[usize], timeouts_at: &[usize]) -> Dataset {
    let obs = (0..n).flat_map(|t| [t as f32, 100.0 + t as f32]).collect();
    let act = (0..n).map(|t| 1000.0 + t as f32).collect();
    let rew = (0..n).map(|t| t as f32 + 1.0).collect();
    let term = (0..n).map(|t| terminals_at.contains(&t)).collect();
    let tout = (0..n).map(|t| timeouts_at.contains(&t)).collect();
    Dataset::new(2, obs, 1, act, rew, term, tout).unwrap()
}

fn starts(data: &Dataset, h: usize, mode: SplitMode) -> Vec<usize> {
    SegmentIndex::build(data, h, 1.0, mode).unwrap().starts().to_vec()
}

/// The definition, by brute force: t is valid iff no step in t..t+H−1 ends a trajectory and
/// observation t+H exists (done = false), or steps t..t+H−2 do not end it and step t+H−1 is a
/// terminal (done = true).
fn oracle(data: &Dataset, h: usize, mode: SplitMode) -> Vec<(usize, bool)> {
    let n = data.len();
    let cuts = |k: usize| mode.cuts_after(data.terminals()[k], data.timeouts()[k]);
    let mut out = Vec::new();
    for t in 0..n {
        if t + h > n {
            break;
        }
        let inner_clear = (t..t + h - 1).all(|k| !cuts(k));
        if inner_clear && data.terminals()[t + h - 1] {
            out.push((t, true));
        } else if inner_clear && !cuts(t + h - 1) && t + h < n {
            out.push((t, false));
        }
    }
    out
}

// ---------------------------------------------------------------- splitting and segment starts

#[test]
fn default_split_mode_is_continuous() {
    assert_eq!(SplitMode::default(), SplitMode::Continuous);
}

#[test]
fn trajectories_cut_at_terminals_always_and_timeouts_only_when_asked() {
    let d = coded(12, &[8], &[3]);
    assert_eq!(trajectories(&d, SplitMode::Continuous), vec![0..=8, 9..=11]);
    assert_eq!(trajectories(&d, SplitMode::CutAtTimeouts), vec![0..=3, 4..=8, 9..=11]);
}

#[test]
fn valid_starts_continuous_cross_timeouts_but_not_terminals() {
    // Steps 0..11, timeout at 3, terminal at 8, H = 2.
    let d = coded(12, &[8], &[3]);
    // [0, 8]: t + 2 ≤ 8 gives 0..=6, plus 7 (window 7, 8 ends at the terminal); [9, 11]: 9.
    assert_eq!(starts(&d, 2, SplitMode::Continuous), vec![0, 1, 2, 3, 4, 5, 6, 7, 9]);
}

#[test]
fn valid_starts_cut_at_timeouts_cross_neither() {
    let d = coded(12, &[8], &[3]);
    // [0, 3]: 0, 1; [4, 8]: 4, 5, 6 and the terminal window 7; [9, 11]: 9.
    assert_eq!(starts(&d, 2, SplitMode::CutAtTimeouts), vec![0, 1, 4, 5, 6, 7, 9]);
}

#[test]
fn short_trajectories_and_terminal_at_the_last_step() {
    // Terminal at 1 (trajectory of 2 steps < H = 3), timeout at 5, terminal at the last step 9.
    let d = coded(10, &[1, 9], &[5]);
    assert_eq!(starts(&d, 3, SplitMode::Continuous), vec![2, 3, 4, 5, 6, 7]);
    // [0, 1]: none; [2, 5]: 2; [6, 9]: 6 and the terminal window 7.
    assert_eq!(starts(&d, 3, SplitMode::CutAtTimeouts), vec![2, 6, 7]);
    // A trajectory of exactly H steps ending at a terminal gives one done segment, no other.
    let d = coded(6, &[2], &[]);
    let idx = SegmentIndex::build(&d, 3, 1.0, SplitMode::Continuous).unwrap();
    assert_eq!(idx.starts(), &[0]);
    assert_eq!(idx.done(0), Some(true));
    assert_eq!(idx.done(1), None);
    // H = 1: every step with a successor, and every terminal step.
    let d = coded(5, &[2], &[0]);
    assert_eq!(starts(&d, 1, SplitMode::Continuous), vec![0, 1, 2, 3]);
    assert_eq!(starts(&d, 1, SplitMode::CutAtTimeouts), vec![1, 2, 3]);
}

#[test]
fn no_segment_when_every_trajectory_is_too_short() {
    let d = coded(3, &[], &[]);
    let idx = SegmentIndex::build(&d, 3, 1.0, SplitMode::Continuous).unwrap();
    assert!(idx.is_empty());
    assert_eq!(idx.gather(&[]).unwrap().batch, 0);
}

#[test]
fn maze2d_like_continuous_data_gives_n_minus_h_segments() {
    // One trajectory, goal switches every 50 steps, no terminals (the D4RL maze2d layout).
    let n = 1000;
    let timeouts: Vec<usize> = (49..n).step_by(50).collect();
    let d = coded(n, &[], &timeouts);
    let h = 30;
    assert_eq!(starts(&d, h, SplitMode::Continuous), (0..n - h).collect::<Vec<_>>());
    let cut = SegmentIndex::build(&d, h, 1.0, SplitMode::CutAtTimeouts).unwrap();
    // 20 episodes of 50 steps: starts e·50 ..= e·50 + 49 − 30.
    assert_eq!(cut.len(), 20 * 20);
    assert_eq!(cut.num_done(), 0);
    for &t in cut.starts() {
        assert!((t..t + h).all(|k| !d.timeouts()[k]), "window {t} crosses a timeout");
    }
}

#[test]
fn starts_match_the_brute_force_definition_on_random_flags() {
    let mut rng = Rng(7);
    for case in 0..60 {
        let n = 1 + (rng.next_u64() % 80) as usize;
        let p_term = [0.0, 0.03, 0.2][case % 3];
        let p_tout = [0.0, 0.05, 0.3][(case / 3) % 3];
        let term: Vec<usize> = (0..n).filter(|_| rng.chance(p_term)).collect();
        let tout: Vec<usize> = (0..n).filter(|_| rng.chance(p_tout)).collect();
        let d = coded(n, &term, &tout);
        for h in [1, 2, 3, 7] {
            for mode in [SplitMode::Continuous, SplitMode::CutAtTimeouts] {
                let idx = SegmentIndex::build(&d, h, 1.0, mode).unwrap();
                let got: Vec<(usize, bool)> =
                    (0..idx.len()).map(|i| (idx.start(i).unwrap(), idx.done(i).unwrap())).collect();
                assert_eq!(got, oracle(&d, h, mode), "case {case} n {n} h {h} {mode:?} term {term:?} tout {tout:?}");
            }
        }
    }
}

// ---------------------------------------------------------------- the off-by-one cases

#[test]
fn next_state_is_exactly_observation_t_plus_h() {
    let d = coded(12, &[8], &[3]);
    for h in [1, 2, 3] {
        let idx = SegmentIndex::build(&d, h, 1.0, SplitMode::Continuous).unwrap();
        for id in 0..idx.len() {
            let t = idx.start(id).unwrap();
            if idx.done(id).unwrap() {
                continue;
            }
            let want = [(t + h) as f32, 100.0 + (t + h) as f32];
            assert_eq!(idx.next_state(id).unwrap(), &want[..], "h {h} t {t}: not s_(t+H)");
            assert_eq!(idx.next_index(id), Some(t + h));
            // Explicitly not the LDCQ (t+H−1) nor the valvarl (t+H+1) convention.
            assert_ne!(idx.next_state(id).unwrap()[0], (t + h - 1) as f32);
            assert_ne!(idx.next_state(id).unwrap()[0], (t + h + 1) as f32);
        }
    }
}

#[test]
fn segment_views_cover_steps_t_to_t_plus_h_minus_one() {
    let d = coded(12, &[8], &[3]);
    let idx = SegmentIndex::build(&d, 3, 1.0, SplitMode::CutAtTimeouts).unwrap();
    let id = idx.starts().iter().position(|&t| t == 4).unwrap();
    assert_eq!(idx.states(id).unwrap(), &[4.0, 104.0, 5.0, 105.0, 6.0, 106.0][..]);
    assert_eq!(idx.actions(id).unwrap(), &[1004.0, 1005.0, 1006.0][..]);
}

#[test]
fn return_uses_rewards_t_to_t_plus_h_minus_one_with_gamma_powers() {
    let d = coded(12, &[], &[]);
    let idx = SegmentIndex::build(&d, 3, 0.5, SplitMode::Continuous).unwrap();
    for id in 0..idx.len() {
        let t = idx.start(id).unwrap() as f32;
        // r_k = k + 1: R = r_t + 0.5 r_{t+1} + 0.25 r_{t+2}.
        let want = (t + 1.0) + 0.5 * (t + 2.0) + 0.25 * (t + 3.0);
        assert_eq!(idx.segment_return(id).unwrap(), want, "t {t}");
    }
    // γ = 1 (LDCQ's default) is the plain sum; γ = 0 keeps only r_t.
    let sum = SegmentIndex::build(&d, 4, 1.0, SplitMode::Continuous).unwrap();
    assert_eq!(sum.segment_return(2).unwrap(), 3.0 + 4.0 + 5.0 + 6.0);
    let first = SegmentIndex::build(&d, 4, 0.0, SplitMode::Continuous).unwrap();
    assert_eq!(first.segment_return(2).unwrap(), 3.0);
}

#[test]
fn a_reward_shift_adds_the_constant_to_every_step_before_discounting() {
    let d = coded(12, &[8], &[]);
    let plain = SegmentIndex::build(&d, 3, 0.5, SplitMode::Continuous).unwrap();
    let shifted = SegmentIndex::build(&d, 3, 0.5, SplitMode::Continuous).unwrap().with_reward_shift(-1.0).unwrap();
    assert_eq!(shifted.reward_shift(), -1.0);
    assert_eq!(plain.starts(), shifted.starts(), "the shift moves no boundary");
    for id in 0..plain.len() {
        let t = plain.start(id).unwrap() as f32;
        // r_k − 1 = k: R = t + 0.5 (t + 1) + 0.25 (t + 2), terminal windows included.
        let want = t + 0.5 * (t + 1.0) + 0.25 * (t + 2.0);
        assert_eq!(shifted.segment_return(id).unwrap(), want, "t {t}");
        assert_eq!(shifted.segment_return(id).unwrap(), plain.segment_return(id).unwrap() - 1.75);
    }
    let ids: Vec<usize> = (0..plain.len()).collect();
    let (a, b) = (plain.gather(&ids).unwrap(), shifted.gather(&ids).unwrap());
    assert_eq!(a.states, b.states);
    assert_eq!(a.done, b.done);
    assert!(a.returns.iter().zip(&b.returns).all(|(x, y)| *y == *x - 1.75));
    assert_eq!((plain.shift_return(), shifted.shift_return()), (0.0, -1.75));
    for bad in [f64::NAN, f64::INFINITY] {
        let r = SegmentIndex::build(&d, 3, 0.5, SplitMode::Continuous).unwrap().with_reward_shift(bad);
        assert!(matches!(r, Err(DataError::InvalidParameter { .. })), "{bad}");
    }
}

#[test]
fn done_only_where_the_window_ends_at_a_terminal() {
    let d = coded(12, &[8], &[3]);
    let idx = SegmentIndex::build(&d, 2, 0.9, SplitMode::Continuous).unwrap();
    let done: Vec<usize> = (0..idx.len()).filter(|&i| idx.done(i).unwrap()).map(|i| idx.start(i).unwrap()).collect();
    assert_eq!(done, vec![7]);
    assert_eq!(idx.num_done(), 1);
    let id = idx.starts().iter().position(|&t| t == 7).unwrap();
    // No successor: next_index is None and next_state is the placeholder s_{t+H−1} = s_8.
    assert_eq!(idx.next_index(id), None);
    assert_eq!(idx.next_state(id).unwrap(), &[8.0, 108.0][..]);
    // The window still carries its reward up to and including the terminal step.
    assert_eq!(idx.segment_return(id).unwrap(), (8.0 + 0.9f64 * 9.0) as f32);
    // Timeouts never set done, in either mode.
    let cut = SegmentIndex::build(&d, 2, 0.9, SplitMode::CutAtTimeouts).unwrap();
    assert_eq!(cut.num_done(), 1);
}

// ---------------------------------------------------------------- gather

#[test]
fn gather_fills_every_buffer_with_the_right_shape_and_values() {
    let d = coded(12, &[8], &[3]);
    let idx = SegmentIndex::build(&d, 2, 0.5, SplitMode::Continuous).unwrap();
    // Segment ids, not steps: id 7 starts at 7 (done), id 8 starts at 9, id 0 at 0.
    let ids = [7, 0, 8, 0];
    let b = idx.gather(&ids).unwrap();
    assert_eq!((b.batch, b.horizon, b.obs_dim, b.act_dim), (4, 2, 2, 1));
    assert_eq!(b.starts, vec![7, 0, 9, 0]);
    assert_eq!(b.states.len(), 4 * 2 * 2);
    assert_eq!(b.actions.len(), 4 * 2);
    assert_eq!(&b.states[..4], &[7.0, 107.0, 8.0, 108.0]);
    assert_eq!(&b.states[8..12], &[9.0, 109.0, 10.0, 110.0]);
    assert_eq!(b.actions, vec![1007.0, 1008.0, 1000.0, 1001.0, 1009.0, 1010.0, 1000.0, 1001.0]);
    assert_eq!(b.s0, vec![7.0, 107.0, 0.0, 100.0, 9.0, 109.0, 0.0, 100.0]);
    assert_eq!(b.next_state, vec![8.0, 108.0, 2.0, 102.0, 11.0, 111.0, 2.0, 102.0]);
    assert_eq!(b.returns, vec![8.0 + 0.5 * 9.0, 1.0 + 0.5 * 2.0, 10.0 + 0.5 * 11.0, 1.0 + 0.5 * 2.0]);
    assert_eq!(b.done, vec![1.0, 0.0, 0.0, 0.0]);

    let t = b.to_tensors(&Device::Cpu).unwrap();
    assert_eq!(t.states.dims(), &[4, 2, 2]);
    assert_eq!(t.actions.dims(), &[4, 2, 1]);
    assert_eq!(t.s0.dims(), &[4, 2]);
    assert_eq!(t.returns.dims(), &[4]);
    assert_eq!(t.next_state.dims(), &[4, 2]);
    assert_eq!(t.done.dims(), &[4]);
    assert_eq!(t.states.flatten_all().unwrap().to_vec1::<f32>().unwrap(), b.states);
}

#[test]
fn gather_into_reuses_buffers_and_rejects_bad_ids_untouched() {
    let d = coded(12, &[8], &[3]);
    let idx = SegmentIndex::build(&d, 2, 1.0, SplitMode::Continuous).unwrap();
    let mut b = idx.gather(&[0, 1, 2]).unwrap();
    idx.gather_into(&[4], &mut b).unwrap();
    assert_eq!(b, idx.gather(&[4]).unwrap());
    let before = b.clone();
    let err = idx.gather_into(&[1, idx.len()], &mut b).unwrap_err();
    assert!(matches!(err, DataError::SegmentOutOfRange { id, len } if id == idx.len() && len == idx.len()), "{err}");
    assert_eq!(b, before);
    assert!(idx.states(idx.len()).is_none() && idx.next_state(idx.len()).is_none());
    // Debug prints shapes and counts, not the data.
    let big = coded(50_000, &[], &[]);
    let dbg = format!("{:?}", SegmentIndex::build(&big, 4, 1.0, SplitMode::Continuous).unwrap());
    assert!(dbg.len() < 300 && dbg.contains("49996"), "{dbg}");
}

#[test]
fn build_rejects_bad_parameters() {
    let d = coded(12, &[], &[]);
    for (h, gamma, name) in [(0, 1.0, "horizon"), (2, 1.5, "gamma"), (2, -0.1, "gamma"), (2, f64::NAN, "gamma")] {
        let err = SegmentIndex::build(&d, h, gamma, SplitMode::Continuous).unwrap_err();
        assert!(matches!(&err, DataError::InvalidParameter { name: n, .. } if n == name), "{err}");
    }
}

// ---------------------------------------------------------------- statistics

#[test]
fn statistics_are_per_dimension_population_mean_and_floored_std() {
    // obs column 0: 1, 2, 3, 4; column 1 constant 5; actions 1e4 ± 0.25 (f64 accumulation).
    let obs = vec![1.0, 5.0, 2.0, 5.0, 3.0, 5.0, 4.0, 5.0];
    let act = vec![10000.0, 10000.5, 10000.0, 10000.5];
    let d = Dataset::new(2, obs, 1, act, vec![0.0; 4], vec![false; 4], vec![false; 4]).unwrap();
    let s = Statistics::compute(&d);
    assert_eq!(s.obs_mean, vec![2.5, 5.0]);
    assert_eq!(s.obs_std, vec![1.25f64.sqrt() as f32, STD_FLOOR as f32]);
    assert_eq!(s.act_mean, vec![10000.25]);
    assert_eq!(s.act_std, vec![0.25]);
    let mut x = vec![4.0, 5.0];
    s.normalize_observations(&mut x);
    assert!((x[0] - 1.5 / 1.25f32.sqrt()).abs() < 1e-6 && x[1] == 0.0, "{x:?}");
    let norm = s.to_normalization();
    assert_eq!((norm.obs_std, norm.act_mean), (s.obs_std.clone(), s.act_mean.clone()));
    let id = Statistics::identity(3, 2);
    assert_eq!((id.obs_mean, id.act_std), (vec![0.0; 3], vec![1.0; 2]));
}

// ---------------------------------------------------------------- validation

fn key_of(err: &DataError) -> &str {
    err.key().unwrap_or("<none>")
}

#[test]
fn constructor_errors_name_the_key() {
    let ok = || (vec![0.0f32; 8], vec![0.0f32; 4], vec![0.0f32; 4], vec![false; 4], vec![false; 4]);
    let build = |o, a, r, te, ti| Dataset::new(2, o, 1, a, r, te, ti);

    let (mut o, a, r, te, ti) = ok();
    o[5] = f32::NAN;
    let err = build(o, a, r, te, ti).unwrap_err();
    assert!(matches!(err, DataError::NonFinite { ref key, row: 2, col: 1, .. } if key == "observations"), "{err}");
    assert!(err.to_string().contains("observations"), "{err}");

    let (o, mut a, r, te, ti) = ok();
    a[3] = f32::INFINITY;
    assert_eq!(key_of(&build(o, a, r, te, ti).unwrap_err()), "actions");

    let (o, a, mut r, te, ti) = ok();
    r[0] = f32::NEG_INFINITY;
    assert_eq!(key_of(&build(o, a, r, te, ti).unwrap_err()), "rewards");

    let (o, a, _, te, ti) = ok();
    let err = build(o, a, vec![0.0; 3], te, ti).unwrap_err();
    assert!(matches!(err, DataError::LengthMismatch { ref key, expected: 4, found: 3 } if key == "rewards"), "{err}");

    let (o, a, r, _, ti) = ok();
    assert_eq!(key_of(&build(o, a, r, vec![false; 5], ti).unwrap_err()), "terminals");
    let (o, a, r, te, _) = ok();
    assert_eq!(key_of(&build(o, a, r, te, vec![true; 2]).unwrap_err()), "timeouts");
    let (o, _, r, te, ti) = ok();
    assert_eq!(key_of(&build(o, vec![0.0; 6], r, te, ti).unwrap_err()), "actions");

    let err = build(vec![], vec![], vec![], vec![], vec![]).unwrap_err();
    assert!(matches!(err, DataError::Empty { ref key } if key == "observations"), "{err}");

    let (_, a, r, te, ti) = ok();
    let err = build(vec![0.0; 7], a, r, te, ti).unwrap_err();
    assert!(matches!(err, DataError::Ragged { ref key, len: 7, width: 2 } if key == "observations"), "{err}");

    let (o, a, r, te, ti) = ok();
    let err = Dataset::new(2, o, 0, a, r, te, ti).unwrap_err();
    assert!(matches!(err, DataError::ZeroWidth { ref key } if key == "actions"), "{err}");

    let (o, a, r, te, ti) = ok();
    let d = build(o, a, r, te, ti).unwrap();
    assert_eq!((d.len(), d.obs_dim(), d.act_dim()), (4, 2, 1));
    assert_eq!(key_of(&d.clone().with_goals(2, vec![0.0; 6]).unwrap_err()), "infos/goal");
    assert_eq!(key_of(&d.clone().with_goals(1, vec![0.0, f32::NAN, 0.0, 0.0]).unwrap_err()), "infos/goal");
    assert_eq!(d.with_goals(1, vec![1.0, 2.0, 3.0, 4.0]).unwrap().goals(), Some(&[1.0, 2.0, 3.0, 4.0][..]));
}

#[test]
fn data_errors_convert_into_the_crate_error_keeping_the_key() {
    let err = Dataset::new(1, vec![f32::NAN], 1, vec![0.0], vec![0.0], vec![false], vec![false]).unwrap_err();
    let crate_err: diar::Error = err.into();
    assert!(matches!(&crate_err, diar::Error::Data(e) if e.key() == Some("observations")), "{crate_err}");
    assert!(crate_err.to_string().contains("observations"), "{crate_err}");
}

// ---------------------------------------------------------------- D4RL HDF5

fn random_dataset(n: usize, obs_dim: usize, act_dim: usize, goal_dim: Option<usize>, seed: u64) -> Dataset {
    let mut rng = Rng(seed);
    let obs = (0..n * obs_dim).map(|_| 10.0 * rng.f32()).collect();
    let act = (0..n * act_dim).map(|_| rng.f32()).collect();
    let rew = (0..n).map(|_| if rng.chance(0.2) { 1.0 } else { 0.0 }).collect();
    let term = (0..n).map(|_| rng.chance(0.01)).collect();
    let tout = (0..n).map(|_| rng.chance(0.02)).collect();
    let d = Dataset::new(obs_dim, obs, act_dim, act, rew, term, tout).unwrap();
    match goal_dim {
        Some(g) => d.with_goals(g, (0..n * g).map(|_| rng.f32()).collect()).unwrap(),
        None => d,
    }
}

#[test]
fn d4rl_round_trip_maze2d_antmaze_kitchen_shapes() {
    let tmp = tempfile::tempdir().unwrap();
    for (name, obs, act, goal) in [("maze2d", 4, 2, Some(2)), ("antmaze", 29, 8, Some(2)), ("kitchen", 60, 9, None)] {
        let d = random_dataset(700, obs, act, goal, obs as u64);
        let path = tmp.path().join(format!("{name}.hdf5"));
        write_d4rl(&path, &d).unwrap();
        let back = read_d4rl(&path).unwrap();
        assert_eq!(back, d, "{name}");
        assert_eq!((back.obs_dim(), back.act_dim(), back.goal_dim()), (obs, act, goal), "{name}");
    }
}

/// The values of one raw array, in some element type.
#[derive(Clone, Copy)]
enum Col<'a> {
    F32(&'a [f32]),
    F64(&'a [f64]),
    U8(&'a [u8]),
    I32(&'a [i32]),
    Bool(&'a [bool]),
}

/// Writes a raw D4RL-style file: each entry is (key, shape, values).
fn write_raw(path: &Path, cols: &[(&str, &[usize], Col)]) {
    let file = hdf5::File::create(path).unwrap();
    for (key, shape, col) in cols {
        let (group, name) = match key.rsplit_once('/') {
            Some((g, n)) => (file.group(g).or_else(|_| file.create_group(g)).unwrap(), n),
            None => ((*file).clone(), *key),
        };
        match col {
            Col::F32(v) => group.new_dataset::<f32>().shape(*shape).create(name).unwrap().write_raw(*v).unwrap(),
            Col::F64(v) => group.new_dataset::<f64>().shape(*shape).create(name).unwrap().write_raw(*v).unwrap(),
            Col::U8(v) => group.new_dataset::<u8>().shape(*shape).create(name).unwrap().write_raw(*v).unwrap(),
            Col::I32(v) => group.new_dataset::<i32>().shape(*shape).create(name).unwrap().write_raw(*v).unwrap(),
            Col::Bool(v) => group.new_dataset::<bool>().shape(*shape).create(name).unwrap().write_raw(*v).unwrap(),
        }
    }
}

const N: usize = 6;

struct Cols {
    obs: Vec<f32>,
    act: Vec<f32>,
    rew: Vec<f32>,
    flags: Vec<bool>,
}

fn cols() -> Cols {
    Cols {
        obs: (0..N * 4).map(|i| i as f32).collect(),
        act: (0..N * 2).map(|i| -(i as f32)).collect(),
        rew: vec![0.0, 1.0, 0.0, 1.0, 1.0, 0.0],
        flags: vec![false, false, true, false, false, false],
    }
}

/// Reads a file written with `replace` substituted for the key it names (or `None` to drop it).
fn read_with(tmp: &Path, key: &str, replace: Option<(&[usize], Col)>) -> Result<Dataset, DataError> {
    let c = cols();
    let path = tmp.join(format!("{}.hdf5", key.replace('/', "_")));
    let defaults: Vec<(&str, Vec<usize>, Col)> = vec![
        ("observations", vec![N, 4], Col::F32(&c.obs)),
        ("actions", vec![N, 2], Col::F32(&c.act)),
        ("rewards", vec![N], Col::F32(&c.rew)),
        ("terminals", vec![N], Col::Bool(&c.flags)),
        ("timeouts", vec![N], Col::Bool(&c.flags)),
    ];
    let mut entries: Vec<(&str, Vec<usize>, Col)> = Vec::new();
    let mut replace = replace;
    for (k, shape, col) in defaults {
        if k == key {
            if let Some((s, col)) = replace.take() {
                entries.push((k, s.to_vec(), col));
            }
        } else {
            entries.push((k, shape, col));
        }
    }
    if let Some((s, col)) = replace.take() {
        entries.push((key, s.to_vec(), col)); // an extra key such as infos/goal
    }
    let refs: Vec<(&str, &[usize], Col)> = entries.iter().map(|(k, s, c)| (*k, s.as_slice(), *c)).collect();
    write_raw(&path, &refs);
    read_d4rl(&path)
}

fn assert_in_file(err: &DataError, tmp: &Path) {
    assert!(err.path().is_some_and(|p| p.starts_with(tmp)), "no file in {err}");
    assert!(err.to_string().contains(tmp.to_str().unwrap()), "message does not name the file: {err}");
}

#[test]
fn d4rl_accepts_f64_floats_and_integer_flags() {
    let tmp = tempfile::tempdir().unwrap();
    let c = cols();
    let path = tmp.path().join("mixed.hdf5");
    let act64: Vec<f64> = c.act.iter().map(|&x| x as f64).collect();
    let rew64: Vec<f64> = c.rew.iter().map(|&x| x as f64).collect();
    let term_u8: Vec<u8> = vec![0, 0, 1, 0, 0, 0];
    let tout_i32: Vec<i32> = vec![0, 0, 0, 0, 7, 0];
    write_raw(
        &path,
        &[
            ("observations", &[N, 4], Col::F32(&c.obs)),
            ("actions", &[N, 2], Col::F64(&act64)),
            ("rewards", &[N], Col::F64(&rew64)),
            ("terminals", &[N], Col::U8(&term_u8)),
            ("timeouts", &[N], Col::I32(&tout_i32)),
            ("infos/qpos", &[N, 2], Col::F32(&c.act)),
        ],
    );
    let d = read_d4rl(&path).unwrap();
    assert_eq!(d.actions(), &c.act[..]);
    assert_eq!(d.rewards(), &c.rew[..]);
    assert_eq!(d.terminals(), &[false, false, true, false, false, false]);
    assert_eq!(d.timeouts(), &[false, false, false, false, true, false]);
    assert_eq!(d.goals(), None);
}

#[test]
fn d4rl_missing_key() {
    let tmp = tempfile::tempdir().unwrap();
    for key in ["observations", "actions", "rewards", "terminals", "timeouts"] {
        let err = read_with(tmp.path(), key, None).unwrap_err();
        assert!(matches!(err.cause(), DataError::MissingKey { key: k } if k == key), "{err}");
        assert_in_file(&err, tmp.path());
        assert!(err.to_string().contains(key), "{err}");
    }
}

#[test]
fn d4rl_wrong_rank() {
    let tmp = tempfile::tempdir().unwrap();
    let c = cols();
    let err = read_with(tmp.path(), "rewards", Some((&[N, 1], Col::F32(&c.rew)))).unwrap_err();
    assert!(
        matches!(err.cause(), DataError::Rank { key, expected: 1, shape } if key == "rewards" && shape == &[N, 1]),
        "{err}"
    );
    assert_in_file(&err, tmp.path());
    let err = read_with(tmp.path(), "observations", Some((&[N * 4], Col::F32(&c.obs)))).unwrap_err();
    assert!(matches!(err.cause(), DataError::Rank { key, expected: 2, .. } if key == "observations"), "{err}");
    let err = read_with(tmp.path(), "infos/goal", Some((&[N], Col::F32(&c.rew)))).unwrap_err();
    assert!(matches!(err.cause(), DataError::Rank { key, .. } if key == "infos/goal"), "{err}");
}

#[test]
fn d4rl_mismatched_n() {
    let tmp = tempfile::tempdir().unwrap();
    let c = cols();
    let err = read_with(tmp.path(), "actions", Some((&[N - 1, 2], Col::F32(&c.act[..(N - 1) * 2])))).unwrap_err();
    assert!(
        matches!(err.cause(), DataError::LengthMismatch { key, expected: N, found } if key == "actions" && *found == N - 1),
        "{err}"
    );
    assert_in_file(&err, tmp.path());
    let err = read_with(tmp.path(), "timeouts", Some((&[N - 2], Col::Bool(&c.flags[..N - 2])))).unwrap_err();
    assert_eq!(key_of(&err), "timeouts");
    let err = read_with(tmp.path(), "infos/goal", Some((&[N + 1, 1], Col::F32(&c.obs[..N + 1])))).unwrap_err();
    assert!(matches!(err.cause(), DataError::LengthMismatch { key, .. } if key == "infos/goal"), "{err}");
}

#[test]
fn d4rl_non_finite_values() {
    let tmp = tempfile::tempdir().unwrap();
    let c = cols();
    let mut rew = c.rew.iter().map(|&x| x as f64).collect::<Vec<_>>();
    rew[4] = f64::NAN;
    let err = read_with(tmp.path(), "rewards", Some((&[N], Col::F64(&rew)))).unwrap_err();
    assert!(matches!(err.cause(), DataError::NonFinite { key, row: 4, .. } if key == "rewards"), "{err}");
    assert_in_file(&err, tmp.path());
    // A finite f64 too large for f32 is rejected, reporting the value as stored.
    rew[4] = 1e300;
    let err = read_with(tmp.path(), "rewards", Some((&[N], Col::F64(&rew)))).unwrap_err();
    assert!(matches!(err.cause(), DataError::NonFinite { value, .. } if *value == 1e300), "{err}");
    let mut obs = c.obs.clone();
    obs[9] = f32::INFINITY;
    let err = read_with(tmp.path(), "observations", Some((&[N, 4], Col::F32(&obs)))).unwrap_err();
    assert!(matches!(err.cause(), DataError::NonFinite { key, row: 2, col: 1, .. } if key == "observations"), "{err}");
}

#[test]
fn d4rl_wrong_dtype() {
    let tmp = tempfile::tempdir().unwrap();
    let ints = vec![0i32; N];
    let err = read_with(tmp.path(), "rewards", Some((&[N], Col::I32(&ints)))).unwrap_err();
    assert!(matches!(err.cause(), DataError::Dtype { key, .. } if key == "rewards"), "{err}");
    let floats = vec![0.0f32; N];
    let err = read_with(tmp.path(), "terminals", Some((&[N], Col::F32(&floats)))).unwrap_err();
    assert!(matches!(err.cause(), DataError::Dtype { key, .. } if key == "terminals"), "{err}");
    assert_in_file(&err, tmp.path());
}

#[test]
fn d4rl_not_an_hdf5_file_and_absent_file() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("bogus.hdf5");
    std::fs::write(&path, b"observations,actions\n1,2\n").unwrap();
    let err = read_d4rl(&path).unwrap_err();
    assert!(matches!(err.cause(), DataError::NotHdf5 { .. }), "{err}");
    assert_eq!(err.path(), Some(path.as_path()));
    let missing = tmp.path().join("absent.hdf5");
    let err = read_d4rl(&missing).unwrap_err();
    assert!(matches!(err.cause(), DataError::Io { .. }), "{err}");
    assert_eq!(err.path(), Some(missing.as_path()));
    // The crate error keeps the file.
    let crate_err: diar::Error = err.into();
    assert!(crate_err.to_string().contains("absent.hdf5"), "{crate_err}");
}

#[test]
fn d4rl_write_into_a_missing_directory_names_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("no-such-dir").join("out.hdf5");
    let err = write_d4rl(&path, &coded(4, &[], &[])).unwrap_err();
    assert!(matches!(err.cause(), DataError::Hdf5 { .. }), "{err}");
    assert_eq!((err.path(), err.key()), (Some(path.as_path()), None));
    assert!(!err.to_string().contains("``"), "{err}");
}

/// The generated D4RL maze2d-umaze file, when this machine has it: D4RL's layout (one trajectory,
/// no terminals, timeouts at goal switches) and N − H segments in continuous mode.
#[test]
fn d4rl_reads_the_generated_maze2d_umaze_file_when_present() {
    let path = std::env::var("DIAR_MAZE2D_UMAZE").unwrap_or_else(|_| "/work/data/maze2d-umaze-v1.hdf5".into());
    if !Path::new(&path).exists() {
        eprintln!("skipped: {path} not present");
        return;
    }
    let d = read_d4rl(&path).unwrap();
    assert_eq!((d.obs_dim(), d.act_dim()), (4, 2));
    assert!(d.terminals().iter().all(|&t| !t));
    assert!(d.timeouts().iter().any(|&t| t));
    let idx = SegmentIndex::build(&d, 30, 1.0, SplitMode::Continuous).unwrap();
    assert_eq!(idx.len(), d.len() - 30);
}
