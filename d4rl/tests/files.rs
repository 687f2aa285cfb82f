//! Tiny files written with the `hdf5` crate (through [`Writer`] and raw) and read back: both key
//! sets, the accepted element types, and one malformed file per check.

use std::path::{Path, PathBuf};

use diar_d4rl::{DataError, KEY_GOALS, Keys, Writer, hdf5, read};

const N: usize = 5;

/// A complete file: 2-wide observations, 1-wide actions, rewards, flags, goals.
fn complete(dir: &Path) -> PathBuf {
    let path = dir.join("complete.hdf5");
    let obs: Vec<f32> = (0..N * 2).map(|i| i as f32).collect();
    let act: Vec<f32> = (0..N).map(|i| -(i as f32)).collect();
    Writer::create(&path)
        .unwrap()
        .floats("observations", &[N, 2], &obs)
        .unwrap()
        .floats("actions", &[N, 1], &act)
        .unwrap()
        .floats("rewards", &[N], &[0.0, 1.0, 0.0, 0.0, 1.0])
        .unwrap()
        .flags("terminals", &[false, false, true, false, false])
        .unwrap()
        .flags("timeouts", &[false, false, false, false, true])
        .unwrap()
        .floats(KEY_GOALS, &[N, 1], &[3.0; N])
        .unwrap();
    path
}

#[test]
fn writes_and_reads_back_both_key_sets() {
    let tmp = tempfile::tempdir().unwrap();
    let path = complete(tmp.path());
    let d = read(&path, &Keys::FULL).unwrap();
    assert_eq!((d.rows, d.obs_dim, d.act_dim), (N, 2, 1));
    assert_eq!(d.observations[9], 9.0);
    assert_eq!(d.actions, [0.0, -1.0, -2.0, -3.0, -4.0]);
    assert_eq!(d.rewards.as_deref(), Some(&[0.0, 1.0, 0.0, 0.0, 1.0][..]));
    assert_eq!(d.goals, Some((1, vec![3.0; N])));
    assert_eq!(d.ends(), [false, false, true, false, true]);
    let p = read(&path, &Keys::POLICY).unwrap();
    assert_eq!((&p.rewards, &p.goals), (&None, &None));
    assert_eq!(p.ends(), d.ends());
}

#[test]
fn accepts_f64_and_integer_flags_and_optional_keys() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("mixed.hdf5");
    let f = hdf5::File::create(&path).unwrap();
    f.new_dataset::<f64>().shape([N, 1]).create("observations").unwrap().write_raw(&[0.5f64; N]).unwrap();
    f.new_dataset::<f32>().shape([N, 1]).create("actions").unwrap().write_raw(&[1.0f32; N]).unwrap();
    f.new_dataset::<u8>().shape([N]).create("timeouts").unwrap().write_raw(&[0u8, 0, 7, 0, 0]).unwrap();
    drop(f);
    // No rewards, terminals or goals: fine for replay, missing for training.
    let d = read(&path, &Keys::POLICY).unwrap();
    assert_eq!(d.observations, [0.5; N]);
    assert_eq!((d.terminals.as_ref(), d.ends()), (None, vec![false, false, true, false, false]));
    let err = read(&path, &Keys::FULL).unwrap_err();
    assert!(matches!(err.cause(), DataError::MissingKey { key } if key == "rewards"), "{err}");
}

/// One malformed file per check, each error naming its key.
#[test]
fn rejects_malformed_files_naming_the_key() {
    let tmp = tempfile::tempdir().unwrap();
    let path = complete(tmp.path());
    let f = hdf5::File::open_rw(&path).unwrap();
    f.unlink("rewards").unwrap();
    f.new_dataset::<f32>().shape([N, 1]).create("rewards").unwrap().write_raw(&[0.0f32; N]).unwrap();
    f.unlink("terminals").unwrap();
    f.new_dataset::<f32>().shape([N]).create("terminals").unwrap().write_raw(&[0.0f32; N]).unwrap();
    f.unlink("timeouts").unwrap();
    f.new_dataset::<bool>().shape([N - 1]).create("timeouts").unwrap().write_raw(&[false; N - 1]).unwrap();
    drop(f);
    let full = Keys::FULL;
    let err = read(&path, &full).unwrap_err();
    assert!(matches!(err.cause(), DataError::Rank { key, expected: 1, shape } if key == "rewards" && shape == &[N, 1]), "{err}");
    assert!(err.to_string().contains("`rewards`") && err.to_string().contains("complete.hdf5"), "{err}");
    let err = read(&path, &Keys { rewards: diar_d4rl::Need::Skip, ..full }).unwrap_err();
    assert!(matches!(err.cause(), DataError::LengthMismatch { key, expected: N, found } if key == "timeouts" && *found == N - 1), "{err}");
    // Element types are checked after every shape: terminals' f32 shows once timeouts is skipped.
    let err = read(&path, &Keys { rewards: diar_d4rl::Need::Skip, timeouts: diar_d4rl::Need::Skip, ..full }).unwrap_err();
    assert!(matches!(err.cause(), DataError::Dtype { key, .. } if key == "terminals"), "{err}");
    assert_eq!(err.key(), Some("terminals"));

    let big = tmp.path().join("big.hdf5");
    let f = hdf5::File::create(&big).unwrap();
    f.new_dataset::<f32>().shape([N, 1]).create("observations").unwrap().write_raw(&[0.0f32; N]).unwrap();
    f.new_dataset::<f64>().shape([N, 1]).create("actions").unwrap().write_raw(&[0.0, 0.0, 1e300, 0.0, 0.0]).unwrap();
    drop(f);
    let err = read(&big, &Keys::POLICY).unwrap_err();
    assert!(matches!(err.cause(), DataError::NonFinite { key, row: 2, col: 0, value } if key == "actions" && *value == 1e300), "{err}");

    let empty = tmp.path().join("empty.hdf5");
    let w = Writer::create(&empty).unwrap();
    w.floats("observations", &[0, 2], &[]).unwrap();
    w.finish().unwrap();
    assert!(matches!(read(&empty, &Keys::POLICY).unwrap_err().cause(), DataError::Empty { .. }));
}

#[test]
fn not_hdf5_absent_and_unwritable_files() {
    let tmp = tempfile::tempdir().unwrap();
    let bogus = tmp.path().join("bogus.hdf5");
    std::fs::write(&bogus, b"observations,actions\n1,2\n").unwrap();
    let err = read(&bogus, &Keys::POLICY).unwrap_err();
    assert!(matches!(err.cause(), DataError::NotHdf5 { .. }), "{err}");
    assert_eq!(err.path(), Some(bogus.as_path()));
    let err = read(tmp.path().join("absent.hdf5"), &Keys::POLICY).unwrap_err();
    assert!(matches!(err.cause(), DataError::Io { .. }) && err.key().is_none(), "{err}");
    assert!(err.to_string().contains("absent.hdf5"), "{err}");
    let err = Writer::create(tmp.path().join("no-such-dir/out.hdf5")).unwrap_err();
    assert!(matches!(err.cause(), DataError::Hdf5 { key, .. } if key.is_empty()), "{err}");
    assert!(!err.to_string().contains("``"), "{err}");
}
