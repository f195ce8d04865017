//! `salsa fetch`: pairs and frames from a `salsa serve`, written as `salsa export` writes.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use dataset_schema::bundle::{FrameBundle, PairBundle};
use dataset_schema::names::{check_bag_name, check_pair_id, parse_frame_index};
use dataset_schema::pairs::PairRecord;
use dataset_schema::FrameRecord;
use salsa::export::{check_pair, write_frame_dir, write_pair_dir, Original};

/// Fetch KEYEXPR (e.g. salsa/NAME/pair/ID, 'salsa/NAME/pairs?kind=object;limit=10',
/// salsa/NAME/frame/BAG/INDEX) into DIR: pairs as DIR/<pair_id>/{original,edited,mask}.png and
/// pair.json, frames as DIR/frames/<bag>/<index>/image.<jpeg|png> and frame.json.
///
/// Any peer that reaches the session can answer, so every reply is checked before anything
/// of it is written: ids and bag names of SPEC.md's form, the key agreeing with the record,
/// images that decode at the frame's size. A reply that fails is named and counted, and
/// nothing of it is written; the exit status is then 1.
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
    /// Zenoh mode: peer, or client of a router (`--connect ROUTER`); a router does not relay
    /// between two of its peers, so behind a router use client.
    #[arg(long, default_value = "peer", value_parser = ["peer", "client"])]
    pub mode: String,
}

/// What a reply's key says it carries (SPEC.md, "Serving").
#[derive(Debug, PartialEq)]
enum ReplyKey<'a> {
    Pair(&'a str),
    Pairs,
    Frame(&'a str, u32),
}

fn reply_key(key: &str) -> Result<ReplyKey<'_>, String> {
    let parts: Vec<&str> = key.split('/').collect();
    match parts.as_slice() {
        ["salsa", _, "pair", id] => Ok(ReplyKey::Pair(check_pair_id(id).map_err(|e| e.to_string())?)),
        ["salsa", _, "pairs"] => Ok(ReplyKey::Pairs),
        ["salsa", _, "frame", bag, index] => {
            Ok(ReplyKey::Frame(check_bag_name(bag).map_err(|e| e.to_string())?, parse_frame_index(index).map_err(|e| e.to_string())?))
        }
        _ => Err("not a pair, pairs or frame key".into()),
    }
}

/// Checks one reply whole, then writes it; returns whether it was a pair (else a frame).
fn take_reply(out: &Path, key: &str, bytes: &[u8]) -> Result<bool, String> {
    let parsed = reply_key(key)?;
    match parsed {
        ReplyKey::Pair(_) | ReplyKey::Pairs => {
            let b = PairBundle::decode(bytes).map_err(|e| e.to_string())?;
            let rec = PairRecord::decode(&b.pair).map_err(|e| e.to_string())?;
            let frame = FrameRecord::decode(&b.frame).map_err(|e| e.to_string())?;
            if let ReplyKey::Pair(id) = parsed {
                if rec.pair.pair_id != id {
                    return Err(format!("the key names pair {id}, the record inside is pair {:?}", rec.pair.pair_id));
                }
            }
            let original = Original::decode(&b.original, "original image")?;
            let checked = check_pair(rec, Some(&frame), &original, &b.patch_png, &b.mask_png)?;
            write_pair_dir(out, &original, &checked).map_err(|e| e.to_string())?;
            Ok(true)
        }
        ReplyKey::Frame(bag, index) => {
            let b = FrameBundle::decode(bytes).map_err(|e| e.to_string())?;
            let rec = FrameRecord::decode(&b.frame).map_err(|e| e.to_string())?;
            if (rec.bag.as_str(), rec.index) != (bag, index) {
                return Err(format!("the key names frame {bag} #{index}, the record inside is frame {:?} #{}", rec.bag, rec.index));
            }
            write_frame_dir(out, &rec, &b.image)?;
            Ok(false)
        }
    }
}

pub fn run(a: FetchArgs) -> anyhow::Result<ExitCode> {
    let config = salsa::net::zenoh_config(&a.mode, &[], &a.connect, a.zenoh_config.as_deref())?;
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
        let (mut pairs, mut frames, mut errors, mut rejected) = (0usize, 0usize, 0usize, 0usize);
        while let Ok(reply) = replies.recv_async().await {
            match reply.result() {
                Err(e) => {
                    errors += 1;
                    eprintln!("error reply: {}", String::from_utf8_lossy(&e.payload().to_bytes()));
                }
                Ok(sample) => {
                    let key = sample.key_expr().as_str();
                    match take_reply(&a.out, key, &sample.payload().to_bytes()) {
                        Ok(true) => pairs += 1,
                        Ok(false) => frames += 1,
                        Err(why) => {
                            rejected += 1;
                            eprintln!("reply on {key}: {why}; nothing of it written");
                        }
                    }
                }
            }
        }
        if let Err(e) = session.close().await {
            eprintln!("closing the zenoh session: {e}");
        }
        println!("fetched {pairs} pairs and {frames} frames into {}; {errors} error replies, {rejected} replies rejected", a.out.display());
        anyhow::Ok(if errors == 0 && rejected == 0 && pairs + frames > 0 { ExitCode::SUCCESS } else { ExitCode::from(1) })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reply_keys_carry_only_well_formed_names() {
        assert_eq!(reply_key("salsa/ds/pair/0123456789abcdef0123").unwrap(), ReplyKey::Pair("0123456789abcdef0123"));
        assert_eq!(reply_key("salsa/ds/pairs").unwrap(), ReplyKey::Pairs);
        assert_eq!(reply_key("salsa/ds/frame/a.bag/7").unwrap(), ReplyKey::Frame("a.bag", 7));
        for bad in ["salsa/ds/pair/..", "salsa/ds/frame/../7", "salsa/ds/frame/a.bag/-1", "salsa/ds/frame/a.bag/x", "salsa/ds/other", "salsa/ds/frame/a/b/7"] {
            assert!(reply_key(bad).is_err(), "{bad}");
        }
    }
}
