//! Writes a seeded random-weight bundle (clearly labelled random in its manifest provenance).
//!
//! ```text
//! cargo run --release -p diar-server --example write_random_bundle -- DIR [--tiny] [--name NAME] [--seed N] [--version V]
//!     [--obs-dim D] [--act-dim A] [--horizon H]
//! ```
//!
//! The repository's placeholder model is
//! `write_random_bundle models/maze2d-umaze --name maze2d-umaze --seed 0` (paper-sized networks,
//! no transformer prior); the test fixture is
//! `write_random_bundle tests/fixtures/bundles/tiny --tiny --name tiny --seed 7`, and the
//! AntMaze-shaped one
//! `write_random_bundle tests/fixtures/bundles/tiny-antmaze --tiny --name tiny-antmaze --seed 7 --obs-dim 29 --act-dim 8 --horizon 20`,
//! and the kitchen-shaped one
//! `write_random_bundle tests/fixtures/bundles/tiny-kitchen --tiny --name tiny-kitchen --seed 7 --obs-dim 60 --act-dim 9 --horizon 20`.

use std::path::PathBuf;

use anyhow::{Context, bail};
use diar::bundle::random::{RandomBundleSpec, write_random_bundle};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let (mut dir, mut tiny, mut name, mut seed, mut version) = (None, false, None, 0u64, None);
    let (mut obs_dim, mut act_dim, mut horizon) = (None, None, None);
    let num = |v: Option<String>, flag: &str| -> anyhow::Result<usize> {
        v.with_context(|| format!("{flag} needs a value"))?.parse().with_context(|| flag.to_string())
    };
    while let Some(a) = args.next() {
        match a.as_str() {
            "--tiny" => tiny = true,
            "--name" => name = Some(args.next().context("--name needs a value")?),
            "--seed" => seed = args.next().context("--seed needs a value")?.parse().context("--seed")?,
            "--version" => version = Some(args.next().context("--version needs a value")?),
            "--obs-dim" => obs_dim = Some(num(args.next(), "--obs-dim")?),
            "--act-dim" => act_dim = Some(num(args.next(), "--act-dim")?),
            "--horizon" => horizon = Some(num(args.next(), "--horizon")?),
            s if s.starts_with("--") => bail!("unknown flag {s}"),
            s => dir = Some(PathBuf::from(s)),
        }
    }
    let dir = dir.context("usage: write_random_bundle DIR [--tiny] [--name NAME] [--seed N] [--version V]")?;
    let name =
        name.unwrap_or_else(|| dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or("random".into()));
    let mut spec = if tiny { RandomBundleSpec::tiny(&name) } else { RandomBundleSpec::paper_sized(&name) };
    spec.with_aux_denoiser = false;
    spec.obs_dim = obs_dim.unwrap_or(spec.obs_dim);
    spec.act_dim = act_dim.unwrap_or(spec.act_dim);
    spec.horizon = horizon.unwrap_or(spec.horizon);
    let manifest = write_random_bundle(&dir, &spec, seed)?;
    if let Some(v) = version {
        // Rewrite the version in place (the manifest's hashes cover the weight files only).
        let path = dir.join(diar::bundle::MANIFEST_FILE);
        let mut m = manifest.clone();
        m.version = v;
        std::fs::write(&path, serde_json::to_string_pretty(&m)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let size: u64 = std::fs::read_dir(&dir)?.filter_map(|e| e.ok()?.metadata().ok()).map(|m| m.len()).sum();
    println!(
        "wrote {} ({} v{}, seed {seed}, {:.1} MB, random weights)",
        dir.display(),
        manifest.name,
        manifest.version,
        size as f64 / 1e6
    );
    Ok(())
}
