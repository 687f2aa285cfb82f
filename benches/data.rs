//! Dataset benchmark: reading a D4RL HDF5 file, indexing its H-step segments under both split
//! modes, the observation statistics, and gathering a batch of segments.
//!
//! `cargo bench --features hdf5 --bench data [-- --quick]` (`--quick`: 1 M synthetic steps
//! instead of 4 M). Rows: the generated maze2d-umaze file when present (`DIAR_MAZE2D_UMAZE`,
//! default `/work/data/maze2d-umaze-v1.hdf5`), and a synthetic maze2d-shaped dataset written
//! twice, contiguous and the way the D4RL/h5py files are laid out (65 536-row chunks, deflate
//! level 4). One run of each operation (a gather: the mean of 100), wall-clock; the machine may
//! be shared, so the table prints the load average.

use std::path::Path;
use std::time::Instant;

use diar::data::d4rl::{hdf5, read_d4rl, write_d4rl};
use diar::data::{Dataset, SegmentIndex, SplitMode, Statistics};

const HORIZON: usize = 30;

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn seconds<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let t = Instant::now();
    let out = f();
    (out, t.elapsed().as_secs_f64())
}

/// One table row: read, index (both modes), statistics and a B = 256 gather of `path`.
fn row(label: &str, path: &Path, write_s: Option<f64>) {
    let (d, read_s) = seconds(|| read_d4rl(path).expect("dataset reads"));
    let (cont, cont_s) = seconds(|| SegmentIndex::build(&d, HORIZON, 0.995, SplitMode::Continuous).expect("indexes"));
    let (cut, cut_s) = seconds(|| SegmentIndex::build(&d, HORIZON, 0.995, SplitMode::CutAtTimeouts).expect("indexes"));
    let (_, stats_s) = seconds(|| Statistics::compute(&d));
    let ids: Vec<usize> = (0..256).map(|i| (i * 7919) % cont.len()).collect();
    let reps = 100;
    let (_, gather_s) = seconds(|| {
        for _ in 0..reps {
            std::hint::black_box(cont.gather(&ids).expect("gathers"));
        }
    });
    let mb = std::fs::metadata(path).map(|m| m.len() as f64 / 1e6).unwrap_or(f64::NAN);
    let write = write_s.map(|s| format!("{s:.3}")).unwrap_or_else(|| "—".into());
    let index = |s: f64, segs: usize| format!("{s:.3} ({segs})");
    println!(
        "| {label:<38} | {:>9} | {mb:>7.1} | {write:>7} | {read_s:>6.3} | {:>25} | {:>25} | {stats_s:>7.3} | {:>9.1} |",
        d.len(),
        index(cont_s, cont.len()),
        index(cut_s, cut.len()),
        gather_s / reps as f64 * 1e6
    );
}

/// Maze2d-shaped values (obs 4, act 2) that encode their step, timeouts every 300 steps.
fn synthetic(n: usize) -> Dataset {
    Dataset::new(
        4,
        (0..n * 4).map(|i| (i % 997) as f32 * 0.01).collect(),
        2,
        (0..n * 2).map(|i| (i % 13) as f32 / 13.0).collect(),
        (0..n).map(|t| (t % 5 == 0) as u8 as f32).collect(),
        vec![false; n],
        (0..n).map(|t| t % 300 == 299).collect(),
    )
    .expect("synthetic dataset is valid")
}

/// Writes `d` as the D4RL/h5py files are laid out: 65 536-row chunks, deflate level 4.
fn write_chunked_deflate(path: &Path, d: &Dataset) {
    let n = d.len();
    let f = hdf5::File::create(path).expect("file created");
    let put = |name: &str, width: usize, v: &[f32]| {
        let shape: Vec<usize> = if width == 1 { vec![n] } else { vec![n, width] };
        let chunk: Vec<usize> = if width == 1 { vec![65536] } else { vec![65536, width] };
        let ds = f.new_dataset::<f32>().chunk(chunk).deflate(4).shape(shape).create(name).expect("dataset created");
        ds.write_raw(v).expect("written");
    };
    put("observations", 4, d.observations());
    put("actions", 2, d.actions());
    put("rewards", 1, d.rewards());
    for (name, v) in [("terminals", d.terminals()), ("timeouts", d.timeouts())] {
        let ds = f.new_dataset::<bool>().chunk(65536).deflate(4).shape(n).create(name).expect("dataset created");
        ds.write_raw(v).expect("written");
    }
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let n = if quick { 1_000_000 } else { 4_000_000 };
    println!("H = {HORIZON} | gather: B = 256 segments, mean of 100 | load average {}", load_average());
    println!(
        "| {:<38} | {:>9} | {:>7} | {:>7} | {:>6} | {:>25} | {:>25} | {:>7} | {:>9} |",
        "dataset", "steps", "file MB", "write s", "read s", "index continuous s (segs)", "index cut s (segs)", "stats s", "gather µs"
    );
    println!("|{}|{}|{}|{}|{}|{}|{}|{}|{}|", "-".repeat(40), "-".repeat(11), "-".repeat(9), "-".repeat(9), "-".repeat(8), "-".repeat(27), "-".repeat(27), "-".repeat(9), "-".repeat(11));
    let real = std::env::var("DIAR_MAZE2D_UMAZE").unwrap_or_else(|_| "/work/data/maze2d-umaze-v1.hdf5".into());
    if Path::new(&real).exists() {
        row("maze2d-umaze-v1 (generated)", Path::new(&real), None);
    }
    let tmp = tempfile::Builder::new().prefix("diar-data-bench").tempdir_in(std::env::temp_dir()).expect("temporary directory");
    let d = synthetic(n);
    let contiguous = tmp.path().join("synthetic.hdf5");
    let ((), write_s) = seconds(|| write_d4rl(&contiguous, &d).expect("written"));
    row(&format!("synthetic {}M, contiguous", n / 1_000_000), &contiguous, Some(write_s));
    let deflate = tmp.path().join("synthetic-deflate.hdf5");
    let ((), write_s) = seconds(|| write_chunked_deflate(&deflate, &d));
    drop(d);
    row(&format!("synthetic {}M, 64k chunks + deflate 4", n / 1_000_000), &deflate, Some(write_s));
}
