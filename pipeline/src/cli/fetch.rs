//! `salsa fetch`: pairs and frames from a `salsa serve`, written as `salsa export` writes.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use dataset_schema::bundle::{FrameBundle, PairBundle};
use dataset_schema::pairs::PairRecord;
use dataset_schema::FrameRecord;

/// Fetch KEYEXPR (e.g. salsa/NAME/pair/ID, 'salsa/NAME/pairs?kind=object;limit=10',
/// salsa/NAME/frame/BAG/INDEX) into DIR: pairs as DIR/<pair_id>/{original,edited,mask}.png and
/// pair.json, frames as DIR/frames/<bag>/<index>/image.<format> and frame.json.
#[derive(Debug, Args)]
pub struct FetchArgs {
    pub keyexpr: String,
    #[arg(long, required = true)]
    pub connect: Vec<String>,
    #[arg(long)]
    pub out: PathBuf,
    /// Seconds to wait for all the replies.
    #[arg(long, default_value_t = 60.0)]
    pub timeout: f64,
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
}

pub fn run(a: FetchArgs) -> anyhow::Result<ExitCode> {
    let config = salsa::net::zenoh_config("peer", &[], &a.connect, a.zenoh_config.as_deref())?;
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    runtime.block_on(async {
        let session = zenoh::open(config).await.map_err(|e| anyhow::anyhow!("opening the zenoh session: {e}"))?;
        let replies = session
            .get(&a.keyexpr)
            .timeout(Duration::from_secs_f64(a.timeout))
            .consolidation(zenoh::query::ConsolidationMode::None)
            .await
            .map_err(|e| anyhow::anyhow!("query {}: {e}", a.keyexpr))?;
        std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
        let (mut pairs, mut frames, mut errors) = (0usize, 0usize, 0usize);
        while let Ok(reply) = replies.recv_async().await {
            match reply.result() {
                Err(e) => {
                    errors += 1;
                    eprintln!("error reply: {}", String::from_utf8_lossy(&e.payload().to_bytes()));
                }
                Ok(sample) => {
                    let key = sample.key_expr().as_str().to_owned();
                    let bytes = sample.payload().to_bytes();
                    if key.contains("/pair/") || key.ends_with("/pairs") {
                        let b = PairBundle::decode(&bytes).with_context(|| format!("reply {key}"))?;
                        let rec = PairRecord::decode(b.pair).with_context(|| format!("reply {key}"))?;
                        let original = salsa::export::jpeg_to_png(b.original, &key)?;
                        salsa::export::write_pair_dir(&a.out, &rec, &original, b.edited_png, b.mask_png)?;
                        pairs += 1;
                    } else if key.contains("/frame/") {
                        let b = FrameBundle::decode(&bytes).with_context(|| format!("reply {key}"))?;
                        let rec = FrameRecord::decode(b.frame).with_context(|| format!("reply {key}"))?;
                        let dir = a.out.join("frames").join(&rec.bag).join(rec.index.to_string());
                        std::fs::create_dir_all(&dir)?;
                        std::fs::write(dir.join(format!("image.{}", if b.image_format.is_empty() { "jpeg" } else { b.image_format })), b.image)?;
                        std::fs::write(dir.join("frame.json"), serde_json::to_string_pretty(&rec.to_json())?)?;
                        frames += 1;
                    } else {
                        anyhow::bail!("reply on {key}: not a pair or frame key");
                    }
                }
            }
        }
        let _ = session.close().await;
        println!("fetched {pairs} pairs and {frames} frames into {}; {errors} error replies", a.out.display());
        anyhow::Ok(if errors == 0 && pairs + frames > 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
    })
}
