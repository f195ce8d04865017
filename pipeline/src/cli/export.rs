//! `salsa export`: pairs as folders of PNG files and JSON, for people and for tools that do
//! not read MCAP.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use clap::Args;
use salsa::dataset::{DatasetReader, PairsReader};

/// Write each pair as DIR/<pair_id>/ with original.png, edited.png, mask.png (lossless, full
/// resolution; the mask is 255 inside the edit) and pair.json (what `inspect pairs` prints).
#[derive(Debug, Args)]
pub struct ExportArgs {
    pub dataset: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
    /// Only pairs of this kind: object, appearance or contrast.
    #[arg(long)]
    pub kind: Option<String>,
    /// At most this many pairs.
    #[arg(long)]
    pub limit: Option<usize>,
}

pub fn run(a: ExportArgs) -> anyhow::Result<ExitCode> {
    if let Some(k) = &a.kind {
        if !["object", "appearance", "contrast"].contains(&k.as_str()) {
            bail!("--kind {k:?}: expected object, appearance or contrast");
        }
    }
    let frames = DatasetReader::open(&a.dataset)?;
    let Some(pairs) = PairsReader::open(&a.dataset)? else {
        bail!("{}: no pairs.mcap (run `salsa build` first)", a.dataset.display());
    };
    let images = frames.images()?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let mut written = 0usize;
    let mut originals: std::collections::BTreeMap<(String, u32), Vec<u8>> = Default::default();
    pairs.for_each(|p| {
        if a.limit.is_some_and(|l| written >= l) || a.kind.as_ref().is_some_and(|k| k != &p.record.pair.kind) {
            return Ok(());
        }
        let key = (p.record.bag.clone(), p.record.frame_index);
        if !originals.contains_key(&key) {
            let jpeg = images.get(&key).ok_or_else(|| salsa::SalsaError::Dataset { path: a.dataset.clone(), what: format!("no frame {key:?} for pair {}", p.record.pair.pair_id) })?;
            let png = salsa::export::jpeg_to_png(jpeg, &format!("{} frame {} #{}", a.dataset.display(), key.0, key.1))?;
            originals.clear(); // pairs come frame by frame
            originals.insert(key.clone(), png);
        }
        salsa::export::write_pair_dir(&a.out, &p.record, &originals[&key], &p.edited_png, &p.mask_png)?;
        written += 1;
        Ok(())
    })?;
    println!("exported {written} pairs to {}", a.out.display());
    Ok(ExitCode::SUCCESS)
}
