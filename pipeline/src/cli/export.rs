//! `salsa export`: pairs as folders of PNG files and JSON, for people and for tools that do
//! not read MCAP.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use clap::Args;
use salsa::dataset::Dataset;
use salsa::export::{check_pair, write_pair_dir, Original};

/// Write each pair as DIR/<pair_id>/ with original.png, edited.png, mask.png (lossless, full
/// resolution: the edited scene is the original with the pair's patch pasted; the mask is 255
/// inside the edit) and pair.json (what `inspect pairs` prints, the patch's rectangle included).
///
/// A pair whose id or bag name is not of the form SPEC.md gives them, or whose patch does
/// not lie inside its frame, is reported and not written; the exit status is then 1.
///
/// `--format gnm` writes the GNM / ViNT / NoMaD / OmniVLA training layout instead (numbered
/// JPEGs and traj_data.pkl per trajectory, every forward stretch of a bag and every pair a
/// trajectory, index.json, and the loaders' split files by bag), through `python -m
/// salsa_workers.gnm_export` (the layout is pickled numpy arrays; its help says what each
/// option changes from upstream's converter).
#[derive(Debug, Args)]
pub struct ExportArgs {
    pub dataset: PathBuf,
    #[arg(long)]
    pub out: PathBuf,
    /// pairs: a folder of PNGs per pair; gnm: visualnav-transformer's trajectory folders.
    #[arg(long, default_value = "pairs", value_parser = ["pairs", "gnm"])]
    pub format: String,
    /// Only pairs of this kind: object, appearance or contrast.
    #[arg(long)]
    pub kind: Option<String>,
    /// At most this many pairs.
    #[arg(long)]
    pub limit: Option<usize>,
    /// gnm: the split files' folder, data_splits/NAME/{train,test}/traj_names.txt.
    #[arg(long, default_value = "scand")]
    pub dataset_name: String,
    /// gnm: the share of the bags (by name) in train, the rest in test.
    #[arg(long, default_value_t = 0.8)]
    pub train_share: f64,
    /// gnm: the loader whose context_size and len_traj_pred frame each pair's trajectory.
    #[arg(long, default_value = "omnivla", value_parser = ["gnm", "vint", "nomad", "omnivla"])]
    pub loader: String,
    /// gnm: frames per second kept, at most the dataset's (upstream's converter: 4) [every frame].
    #[arg(long)]
    pub rate: Option<f64>,
    /// gnm: WIDTHxHEIGHT after the loaders' centre crop to 4:3, or full for the stored JPEGs.
    #[arg(long, default_value = "160x120")]
    pub image_size: String,
    /// gnm: keep the stretches where the robot goes backward or stands (upstream cuts them).
    #[arg(long)]
    pub keep_backwards: bool,
}

pub fn run(a: ExportArgs) -> anyhow::Result<ExitCode> {
    if let Some(k) = &a.kind {
        if !dataset_schema::definitions::PAIR_KINDS.contains(&k.as_str()) {
            bail!("--kind {k:?}: expected object, appearance or contrast");
        }
    }
    if a.format == "gnm" {
        if a.kind.is_some() || a.limit.is_some() {
            bail!("--kind and --limit apply to --format pairs; the GNM layout holds every bag and pair");
        }
        // The dataset must open here first: the same error, whoever reads it.
        Dataset::open(&a.dataset)?;
        let python = super::python(&super::load_config(None)?);
        let mut command = std::process::Command::new(&python);
        command.args(["-m", "salsa_workers.gnm_export"]).arg(&a.dataset).arg("--out").arg(&a.out);
        command.args(["--dataset-name", &a.dataset_name, "--train-share", &a.train_share.to_string()]);
        command.args(["--loader", &a.loader, "--image-size", &a.image_size]);
        if let Some(rate) = a.rate {
            command.args(["--rate", &rate.to_string()]);
        }
        if a.keep_backwards {
            command.arg("--keep-backwards");
        }
        let status = command
            .status()
            .with_context(|| format!("running {} -m salsa_workers.gnm_export (set SALSA_PYTHON to a Python with salsa_workers)", python.display()))?;
        return Ok(if status.success() { ExitCode::SUCCESS } else { ExitCode::from(status.code().map_or(1, |c| c.clamp(1, 255) as u8)) });
    }
    let ds = Dataset::open(&a.dataset)?;
    if !ds.is_built() {
        bail!("{}: no pairs.mcap (run `salsa build` first)", a.dataset.display());
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let (mut written, mut refused) = (0usize, 0usize);
    // Pairs come frame by frame: one frame's original is decoded once.
    let mut original: Option<((String, u32), Original)> = None;
    let wanted = ds.pairs().iter().filter(|p| a.kind.as_ref().is_none_or(|k| k == &p.record.pair.kind));
    for p in wanted.take(a.limit.unwrap_or(usize::MAX)) {
        let frame = ds.frame_of(p);
        if original.as_ref().is_none_or(|(key, _)| *key != frame.key()) {
            let (_, jpeg) = ds.image(frame)?;
            let decoded = Original::decode(jpeg, &format!("{} frame {} #{}", ds.frames_path().display(), frame.record.bag, frame.record.index))
                .map_err(anyhow::Error::msg)?;
            original = Some((frame.key(), decoded));
        }
        let (_, o) = original.as_ref().expect("set above");
        let (patch, mask) = ds.pair_images(p)?;
        match check_pair(p.record.clone(), Some(&frame.record), o, patch, mask) {
            Ok(checked) => {
                write_pair_dir(&a.out, o, &checked)?;
                written += 1;
            }
            Err(why) => {
                eprintln!("{}: not exported: {why}", ds.pairs_path().display());
                refused += 1;
            }
        }
    }
    println!("exported {written} pairs to {}{}", a.out.display(), if refused > 0 { format!("; {refused} refused") } else { String::new() });
    Ok(if refused == 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
