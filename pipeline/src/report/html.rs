//! The report as files: `index.html` (self-contained but for its sample images, which sit
//! beside it in `img/`), `report.json`, `img/*.jpg`.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write;
use std::path::{Path, PathBuf};

use image::{imageops, Rgb, RgbImage};

use super::svg::{bars, escape, funnel, histogram, lines, scatter};
use super::{report_err, PairRef, Report, Stats};
use crate::dataset::Dataset;
use crate::error::SalsaResult;
use crate::export::{rebuild_pair, PairPixels};

const THUMB_H: u32 = 150;

/// A crop around the pair's boxes (half their size again on each side), scaled to THUMB_H.
fn crop(img: &RgbImage, boxes: &[[f64; 4]]) -> RgbImage {
    let (w, h) = (img.width() as f64, img.height() as f64);
    let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0.0f64, 0.0f64);
    for b in boxes {
        x0 = x0.min(b[0]);
        y0 = y0.min(b[1]);
        x1 = x1.max(b[2]);
        y1 = y1.max(b[3]);
    }
    if x1 <= x0 || y1 <= y0 {
        (x0, y0, x1, y1) = (0.0, 0.0, w, h);
    }
    let (mx, my) = ((x1 - x0) * 0.5, (y1 - y0) * 0.5);
    let (cx0, cy0) = ((x0 - mx).max(0.0), (y0 - my).max(0.0));
    let (cx1, cy1) = ((x1 + mx).min(w), (y1 + my).min(h));
    let c = imageops::crop_imm(img, cx0 as u32, cy0 as u32, ((cx1 - cx0) as u32).max(1), ((cy1 - cy0) as u32).max(1)).to_image();
    let tw = ((c.width() as f64 * THUMB_H as f64 / c.height() as f64).round() as u32).clamp(1, 3 * THUMB_H);
    imageops::resize(&c, tw, THUMB_H, imageops::FilterType::Triangle)
}

fn overlay(edited: &RgbImage, mask: &image::GrayImage) -> RgbImage {
    let mut out = edited.clone();
    for (x, y, p) in out.enumerate_pixels_mut() {
        if mask.get_pixel(x.min(mask.width() - 1), y.min(mask.height() - 1)).0[0] > 127 {
            let Rgb([r, g, b]) = *p;
            *p = Rgb([((r as u16 + 255) / 2) as u8, g / 2, b / 2]);
        }
    }
    out
}

fn save_jpeg(img: &RgbImage, path: &Path) -> SalsaResult<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).map_err(|e| report_err(path, e))?);
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut f, 85).encode_image(img).map_err(|e| report_err(path, e))
}

/// Writes the three thumbnails of every pair the page shows; returns pair id -> file stem.
fn thumbnails(dataset: &Path, report: &Report, img_dir: &Path) -> SalsaResult<BTreeMap<String, String>> {
    let shown: BTreeSet<&str> = report.samples.values().chain(report.worst.values()).flatten().map(|p| p.pair_id.as_str()).collect();
    let mut done = BTreeMap::new();
    if shown.is_empty() {
        return Ok(done);
    }
    let ds = Dataset::open(dataset)?;
    std::fs::create_dir_all(img_dir).map_err(|e| report_err(img_dir, e))?;
    for id in shown {
        let bad = |what: String| report_err(dataset, format!("pair {id}: {what}"));
        // The id names files: only the SPEC's form may.
        dataset_schema::names::check_pair_id(id).map_err(|e| bad(e.to_string()))?;
        let p = &ds.pairs()[ds.pair_position(id).ok_or_else(|| bad("not in pairs.mcap".into()))?];
        let (_, jpeg) = ds.image(ds.frame_of(p))?;
        let (patch_png, mask_png) = ds.pair_images(p)?;
        let original = image::load_from_memory_with_format(jpeg, image::ImageFormat::Jpeg).map_err(|e| bad(e.to_string()))?.into_rgb8();
        let PairPixels { edited, mask } = rebuild_pair(&original, p.record.pair.patch, patch_png, mask_png, "").map_err(bad)?;
        let boxes = &p.record.pair.boxes;
        save_jpeg(&crop(&original, boxes), &img_dir.join(format!("{id}-original.jpg")))?;
        save_jpeg(&crop(&edited, boxes), &img_dir.join(format!("{id}-edited.jpg")))?;
        save_jpeg(&crop(&overlay(&edited, &mask), boxes), &img_dir.join(format!("{id}-mask.jpg")))?;
        done.insert(id.to_owned(), id.to_owned());
    }
    Ok(done)
}

fn map_bars(class: &str, title: &str, m: &BTreeMap<String, u64>, x_label: &str) -> String {
    let labels: Vec<String> = m.keys().cloned().collect();
    let values: Vec<f64> = m.values().map(|v| *v as f64).collect();
    bars(class, title, &labels, &values, x_label)
}

fn pair_row(p: &PairRef, thumbs: &BTreeMap<String, String>) -> String {
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<div class="pair" data-pair="{id}"><div class="cap">{label} <code>{id}</code> {bag} #{f} · {v:.3}</div>"#,
        id = escape(&p.pair_id),
        label = escape(&p.label),
        bag = escape(&p.bag),
        f = p.frame_index,
        v = p.value
    );
    if let Some(stem) = thumbs.get(&p.pair_id) {
        for (what, title) in [("original", "original"), ("edited", "edited"), ("mask", "mask overlay")] {
            let _ =
                write!(s, r#"<figure><img src="img/{stem}-{what}.jpg" alt="{title} of {stem}"><figcaption>{title}</figcaption></figure>"#, stem = escape(stem));
        }
    }
    s.push_str("</div>");
    s
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |v| format!("{v:.digits$}"))
}

/// The section of a reference-trainer run: its loss curves, its held-out metrics against the
/// recorded trajectories', and its layer-wise probe.
fn training_run(h: &mut String, run: &super::run::TrainingRun) {
    let stages: BTreeMap<u32, usize> = run.epochs.iter().fold(BTreeMap::new(), |mut m, e| {
        *m.entry(e.stage).or_default() += 1;
        m
    });
    let per_stage = stages.iter().map(|(s, n)| format!("stage {s}: {n}")).collect::<Vec<_>>().join(", ");
    let _ = write!(
        h,
        r#"<h2>Training run</h2><p><code>{}</code>: {} epochs ({}), each loss term's mean per epoch in the order they ran.</p><div class="plots">"#,
        escape(&run.run),
        run.epochs.len(),
        if per_stage.is_empty() { "none".to_owned() } else { per_stage }
    );
    for (term, points) in run.curves() {
        h.push_str(&lines("loss", &format!("loss term {term}"), run.epochs.len(), &points, &[], "epoch of the run (stage 1's, then stage 2's)", term));
    }
    h.push_str("</div>");
    if let Some(e) = &run.held_out {
        let (p, b) = (&e.predictions, &e.baseline);
        let rate = |v: Option<f64>| v.map_or("-".into(), |v| format!("{:.1}%", 100.0 * v));
        let rows: [(&str, String, String); 8] = [
            ("frames scored", p.frames.to_string(), b.frames.to_string()),
            (&format!("near-collisions (clearance < {} m)", e.near_collision_m), p.nc_count.to_string(), b.nc_count.to_string()),
            ("mean minimum clearance (m)", opt(p.mean_min_clearance, 3), opt(b.mean_min_clearance, 3)),
            ("danger frames resolved", rate(p.danger_resolved_rate), rate(b.danger_resolved_rate)),
            ("new near-collisions on safe frames", rate(p.new_nc_on_safe_rate), rate(b.new_nc_on_safe_rate)),
            ("goal completion", opt(p.goal_completion_ratio, 3), opt(b.goal_completion_ratio, 3)),
            ("CF-Acc (object pairs)", opt(p.cf_acc, 3), opt(b.cf_acc, 3)),
            ("differential clearance (m)", opt(p.diff_clearance, 3), opt(b.diff_clearance, 3)),
        ];
        let _ = write!(
            h,
            r#"<p>Held out: {} danger frames, {} safe frames, {} object pairs ({} frames without a scan and {} pairs without placed people are not scored; <code>salsa eval</code>).</p><table class="held-out"><tr><th>metric</th><th>policy</th><th>recorded</th></tr>"#,
            p.danger_frames, p.safe_frames, p.pairs, e.frames_without_scan, e.pairs_without_people
        );
        for (name, policy, recorded) in rows {
            let _ = write!(h, r#"<tr><td>{}</td><td>{policy}</td><td>{recorded}</td></tr>"#, escape(name));
        }
        h.push_str("</table>");
    }
    if !run.probe.is_empty() {
        // The input layer first, then the blocks in their order.
        let mut layers: Vec<&String> = run.probe.values().flat_map(|p| p.layers.keys()).collect();
        layers.sort_by_key(|l| (l.as_str() != "input", l.len(), l.as_str()));
        layers.dedup();
        let networks: Vec<&String> = run.probe.keys().collect();
        let first = run.probe.values().next().expect("not empty");
        let _ = write!(
            h,
            r#"<p>Layer-wise probe: per layer, a linear probe's held-out accuracy at telling person scenes from their object scenes ({} of {} pairs held out). 0.5 is chance; an untrained network that scores well above it sees the edit, not the person.</p><table class="probe"><tr><th>layer</th>"#,
            first.held_out_pairs, first.pairs
        );
        for n in &networks {
            let _ = write!(h, "<th>{}</th>", escape(n));
        }
        h.push_str("</tr>");
        for l in &layers {
            let _ = write!(h, r#"<tr data-layer="{l}"><td>{l}</td>"#, l = escape(l));
            for n in &networks {
                let _ = write!(h, "<td>{}</td>", opt(run.probe[*n].layers.get(*l).copied(), 3));
            }
            h.push_str("</tr>");
        }
        h.push_str("</table>");
    }
}

pub fn write(dataset: &Path, report: &Report, out: &Path) -> SalsaResult<PathBuf> {
    std::fs::create_dir_all(out).map_err(|e| report_err(out, e))?;
    let json = serde_json::to_string_pretty(report).expect("serializable");
    std::fs::write(out.join("report.json"), json + "\n").map_err(|e| report_err(out, e))?;
    let img_dir = out.join("img");
    let _ = std::fs::remove_dir_all(&img_dir);
    let thumbs = thumbnails(dataset, report, &img_dir)?;
    let r = report;

    let mut h = String::new();
    let _ = write!(
        h,
        r#"<!doctype html><html lang="en"><head><meta charset="utf-8"><title>salsa report: {name}</title><style>
body{{font:14px/1.4 system-ui,sans-serif;margin:24px;color:#222;max-width:1150px}}
h1{{font-size:22px}} h2{{font-size:17px;margin-top:28px;border-bottom:1px solid #ddd}}
table{{border-collapse:collapse}} td,th{{border:1px solid #ddd;padding:3px 8px;text-align:right}} th{{background:#f4f4f4}} td:first-child{{text-align:left}}
.checks li{{margin:2px 0}} .ok{{color:#17672a}} .fail{{color:#b00020;font-weight:600}}
.plots{{display:flex;flex-wrap:wrap;gap:12px}} svg.plot{{background:#fafafa;border:1px solid #eee}}
svg .bar{{fill:#4c78a8}} svg polyline.line{{stroke:#4c78a8;stroke-width:1.5}} svg .mark{{stroke:#999}} svg .pt{{fill:#4c78a8;opacity:.6}} svg polyline.profile{{stroke:#e45756;stroke-width:1.5}} svg polyline.fitted{{stroke:#54a24b;stroke-width:1.5}} svg text.profile{{fill:#e45756}} svg text.fitted{{fill:#54a24b}} svg .g{{stroke:#e4e4e4}} svg .a{{font-size:10px;fill:#555}} svg .t{{font-size:12px;font-weight:600;fill:#222}}
.pair{{display:inline-block;margin:6px 10px 10px 0;vertical-align:top}} .pair figure{{display:inline-block;margin:0 4px 0 0}}
.pair img{{height:{THUMB_H}px;display:block}} figcaption,.cap{{font-size:11px;color:#555}} code{{font-size:11px}}
</style></head><body>
<h1>salsa dataset report</h1><p><code>{name}</code> · format {fv} · {tv}{status}</p>"#,
        name = escape(&r.dataset),
        fv = escape(&r.format_version),
        tv = escape(&r.tool_version),
        status = r.build_status.as_ref().map_or(String::new(), |s| format!(" · build {}", escape(s)))
    );

    let failed = r.checks.iter().filter(|c| !c.ok).count();
    let _ = write!(h, r#"<h2>Checks: {} failed of {}</h2><ul class="checks">"#, failed, r.checks.len());
    for c in &r.checks {
        let _ = write!(
            h,
            r#"<li class="{}" data-check="{}">{} {}: {}</li>"#,
            if c.ok { "ok" } else { "fail" },
            escape(&c.name),
            if c.ok { "✓" } else { "✗" },
            escape(&c.name),
            escape(&c.detail)
        );
    }
    h.push_str("</ul>");

    let f = &r.funnel;
    let steps = vec![
        ("frames".to_owned(), f.frames),
        ("with people".to_owned(), f.frames_with_people),
        ("relevant".to_owned(), f.relevant_frames),
        ("pairs generated".to_owned(), f.pairs_generated),
        ("pairs verified".to_owned(), f.pairs_verified),
    ];
    let _ = write!(
        h,
        r#"<h2>Funnel</h2><div class="plots">{}{}{}{}</div>"#,
        funnel("funnel", "frames to verified pairs", &steps),
        map_bars("drops", "drops by reason", &r.drops, "reason"),
        map_bars("rejected", "rejected detections by reason", &r.detections_rejected, "reason"),
        map_bars("placements", "detections by how their ground was placed", &r.placements, "placement")
    );
    let unplaced = r.detections_rejected.get("unplaced").copied().unwrap_or(0);
    let _ = write!(
        h,
        "<p>{} person detections, {} relevant. {unplaced} unplaced: their ground contact is a guess (only an uncalibrated camera model placed them, \
         or the LiDAR and a calibrated camera disagree), so they are never relevant and never replaced by an object; give the camera's \
         intrinsics and mount, or run <code>salsa calibrate</code>, to place them.</p>",
        r.detections, r.detections_relevant
    );

    h.push_str("<h2>Per bag</h2><table><tr><th>bag</th><th>frames</th><th>with people</th><th>relevant</th><th>pairs generated</th><th>verified</th><th>near-collisions</th><th>NORMAL</th><th>SLOW_AVOID</th><th>STOP</th><th>unknown</th></tr>");
    for b in &r.per_bag {
        let t = |k: &str| b.tiers.get(k).copied().unwrap_or(0);
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            escape(&b.bag),
            b.funnel.frames,
            b.funnel.frames_with_people,
            b.funnel.relevant_frames,
            b.funnel.pairs_generated,
            b.funnel.pairs_verified,
            b.near_collisions,
            t("NORMAL"),
            t("SLOW_AVOID"),
            t("STOP"),
            t("unknown")
        );
    }
    h.push_str("</table>");

    if let Some(sch) = &r.scheduling {
        let lost: u64 = sch.lost.values().sum();
        let causes =
            if sch.lost.is_empty() { "none".to_owned() } else { sch.lost.iter().map(|(k, v)| format!("{} {v}", escape(k))).collect::<Vec<_>>().join(", ") };
        let _ = write!(
            h,
            "<h2>Scheduling</h2><p>Work items lost and sent again: {lost} ({causes}); slow items (kept while their worker heartbeated): {}; strikes against workers: {}.</p>",
            sch.slow, sch.strikes
        );
        if !sch.items.is_empty() {
            h.push_str("<table><tr><th>item</th><th>what happened</th></tr>");
            for (item, events) in &sch.items {
                let _ = write!(h, "<tr><td>{}</td><td>{}</td></tr>", escape(item), events.iter().map(|e| escape(e)).collect::<Vec<_>>().join("<br>"));
            }
            h.push_str("</table>");
        }
    }

    let oracle_labels: Vec<String> = (0..r.oracle_hist.len()).map(|i| i.to_string()).collect();
    let oracle_values: Vec<f64> = r.oracle_hist.iter().map(|v| *v as f64).collect();
    let _ = write!(
        h,
        r#"<h2>Labels</h2><p>Near-collisions (clearance &lt; the configured distance): {} ({} of frames with a known clearance). Clearance: median {} m; future clearance: median {} m.</p><div class="plots">{}{}{}{}</div>"#,
        r.near_collisions,
        r.near_collision_rate.map_or("-".into(), |v| format!("{:.1}%", 100.0 * v)),
        opt(r.clearance.median, 2),
        opt(r.future_clearance.median, 2),
        map_bars("tiers", "frames by tier", &r.tiers, "tier"),
        histogram("clearance", "clearance of the recorded path", &r.clearance_hist, "m"),
        histogram("future-clearance", "future minimum clearance", &r.future_clearance_hist, "m"),
        bars("oracle", "oracle candidate (0: recorded path)", &oracle_labels, &oracle_values, "candidate index"),
    );

    let _ = write!(
        h,
        r#"<h2>Pairs</h2><div class="plots">{}{}{}{}</div>"#,
        map_bars("kinds", "verified pairs by kind", &r.kinds, "kind"),
        map_bars("categories", "object pairs by category", &r.categories, "category"),
        map_bars("attributes", "appearance pairs by attribute", &r.attributes, "attribute"),
        map_bars("contrasts", "contrast pairs by level", &r.contrasts, "contrast"),
    );
    let _ = write!(
        h,
        r#"<h2>Saliency and masks</h2><p>Saliency (ΔE of the region against a ring around it), object pairs: person median {} (n {}), object median {} (n {}). Mask area: median {} of the image, max {}.</p><div class="plots">{}{}{}</div>"#,
        opt(r.saliency_person.median, 1),
        r.saliency_person.n,
        opt(r.saliency_object.median, 1),
        r.saliency_object.n,
        opt(r.mask_area.median, 4),
        opt(r.mask_area.max, 4),
        histogram("saliency-person", "saliency of the person (original)", &r.saliency_person_hist, "ΔE"),
        histogram("saliency-object", "saliency of the object (edited)", &r.saliency_object_hist, "ΔE"),
        histogram("mask-area", "edit mask area", &r.mask_area_hist, "share of the image"),
    );
    let _ = write!(
        h,
        r#"<h2>Verification</h2><p>Outside-mask PSNR: min {} dB, median {} dB; {} pairs below {} dB. Person gone from object scenes: {} of {} object pairs that kept their outside pixels.</p>"#,
        opt(r.psnr_outside_mask.min, 1),
        opt(r.psnr_outside_mask.median, 1),
        r.leaking_pairs,
        super::LEAK_PSNR_DB,
        r.person_gone_rate.map_or("-".into(), |v| format!("{:.1}%", 100.0 * v)),
        r.object_pairs_checked
    );
    if !r.seam_by_kind.is_empty() {
        // SPEC.md, "Pairs": about 1 where an edit's border is as busy as its surroundings.
        h.push_str(r#"<table class="seams"><tr><th>seam (border gradient / surroundings')</th><th>pairs</th><th>median</th><th>max</th></tr>"#);
        let rows = r.seam_by_kind.iter().map(|(k, v)| (k.clone(), v)).chain(r.seam_by_category.iter().map(|(c, v)| (format!("object: {c}"), v)));
        for (name, st) in rows {
            let _ = write!(h, "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>", escape(&name), st.n, opt(st.median, 2), opt(st.max, 2));
        }
        h.push_str("</table>");
    }
    if !r.detectability_by_category.is_empty() {
        // SPEC.md, "Pairs": about 1 where an object's edit has its surroundings' statistics.
        h.push_str(concat!(
            r#"<table class="detectability"><tr><th>object category</th><th>pairs</th>"#,
            r#"<th>noise inside / around, median (min-max)</th><th>sharpness inside / around, median (min-max)</th></tr>"#
        ));
        let cell = |s: &Stats| format!("{} ({}-{})", opt(s.median, 2), opt(s.min, 2), opt(s.max, 2));
        for (category, d) in &r.detectability_by_category {
            let _ = write!(
                h,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                escape(category),
                d.noise_ratio.n.max(d.sharpness_ratio.n),
                cell(&d.noise_ratio),
                cell(&d.sharpness_ratio)
            );
        }
        h.push_str("</table>");
    }
    if !r.judges.is_empty() {
        let share = |n: u64, of: u64| if of == 0 { "-".to_owned() } else { format!("{:.1}% of {of}", 100.0 * n as f64 / of as f64) };
        h.push_str(
            r#"<table class="judges"><tr><th>judge</th><th>role</th><th>person gone (object pairs)</th><th>person present (appearance pairs)</th></tr>"#,
        );
        for (name, j) in &r.judges {
            let _ = write!(
                h,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                escape(name),
                escape(&j.role),
                share(j.object_person_gone, j.object_checked),
                share(j.appearance_person_present, j.appearance_checked)
            );
        }
        let _ = write!(h, "</table><p>The detector and the independent judge disagree on {} (pair, person) verdicts; a pair verifies only where every judge agrees it should.</p>", r.judge_disagreements);
    }

    if let Some(c) = &r.classifier {
        let _ = write!(
            h,
            r#"<h2>Can anything tell?</h2><p>A classifier fitted to tell the band along each edit's boundary from the same band unedited, on {} pairs, scored on {} held out by frame{}: ROC AUC 0.5 means it cannot tell the edits from the recording, 1.0 that it always can (<code>python -m salsa_workers.detectability</code>). The interval is the AUC's 5th to 95th percentile over the frames resampled. The pairs it finds easiest are among those for review below.</p><table class="classifier"><tr><th>group</th><th>held-out ROC AUC</th><th>90% interval</th></tr>"#,
            c.pairs,
            c.held_out_pairs,
            c.folds.map(|k| format!(" ({k} folds of frames, each scored by the classifier fitted on the others)")).unwrap_or_default()
        );
        for (group, auc) in &c.auc {
            let interval = match c.auc_interval.get(group) {
                Some(Some([lo, hi])) => format!("{lo:.3} to {hi:.3}"),
                _ => "-".to_owned(),
            };
            let _ = write!(h, r#"<tr data-group="{g}"><td>{g}</td><td>{}</td><td>{interval}</td></tr>"#, opt(*auc, 3), g = escape(group));
        }
        h.push_str("</table>");
    }

    if let Some(run) = &r.run {
        training_run(&mut h, run);
    }

    if !r.camera_mounts.is_empty() {
        h.push_str(r#"<h2>Camera mount</h2><p>The feet of the people the LiDAR placed, against their distance: on the profile's curve when the camera is where the profile assumes it; <code>salsa calibrate</code> fits the other curve.</p><div class="plots">"#);
        for m in &r.camera_mounts {
            let fit = match &m.fit {
                Some(f) => format!(
                    "fitted: pitch {:+.2} deg, roll {:+.2} deg, camera {:.3} m above base_link; {} of {} people, residual {:.1} px (profile {:.1} px)",
                    f.pitch_rad.to_degrees(),
                    f.roll_rad.to_degrees(),
                    f.mount_z_m,
                    f.used,
                    f.given,
                    f.rms_px,
                    f.profile_rms_px
                ),
                None => format!("{} people: too few to fit", m.points.len()),
            };
            h.push_str(&scatter(
                "camera-mount",
                &format!("{}: foot row against LiDAR distance", m.robot),
                &m.points,
                &[("profile's camera", "profile", &m.profile_curve), ("fitted camera", "fitted", &m.fitted_curve)],
                "distance from the camera (m)",
                "foot row (px)",
            ));
            let _ = write!(h, r#"<p class="mount-fit">{}: {}</p>"#, escape(&m.robot), escape(&fit));
        }
        h.push_str("</div>");
    }

    h.push_str(r#"<h2>Samples by category</h2><div class="samples">"#);
    for (cat, list) in &r.samples {
        let _ = write!(h, "<h3>{}</h3>", escape(cat));
        for p in list {
            h.push_str(&pair_row(p, &thumbs));
        }
    }
    h.push_str("</div><h2>For review: the worst pairs by each check</h2><div class=\"worst\">");
    for (check, list) in &r.worst {
        let _ = write!(h, "<h3>{}</h3>", escape(check));
        for p in list {
            h.push_str(&pair_row(p, &thumbs));
        }
    }
    h.push_str("</div>");
    // For people nothing; for the report's tests, what the browser really drew.
    h.push_str(
        r#"<script>
window.addEventListener("load", function () {
  var imgs = Array.prototype.slice.call(document.images);
  var plots = Array.prototype.slice.call(document.querySelectorAll("svg.plot"));
  var withBars = plots.filter(function (s) { return s.querySelectorAll(".bar, .pt").length > 0; });
  var drawn = withBars.filter(function (s) { var b = s.getBBox(); return b.width > 0 && b.height > 0; });
  document.body.setAttribute("data-plots-with-bars", String(withBars.length));
  document.body.setAttribute("data-images", String(imgs.length));
  document.body.setAttribute("data-images-loaded", String(imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length));
  document.body.setAttribute("data-plots", String(plots.length));
  document.body.setAttribute("data-plots-drawn", String(drawn.length));
});
</script></body></html>
"#,
    );
    let index = out.join("index.html");
    std::fs::write(&index, h).map_err(|e| report_err(&index, e))?;
    Ok(index)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pair_row_escapes_what_the_dataset_says_and_shows_its_three_images() {
        let p = PairRef {
            pair_id: "0a1b\"><img src=x>".into(),
            bag: "<b>bag</b>.bag".into(),
            frame_index: 7,
            kind: "object".into(),
            label: "seam & <i>".into(),
            value: 0.12345,
        };
        let none = pair_row(&p, &BTreeMap::new());
        assert!(!none.contains("<img src=x>") && !none.contains("<b>") && !none.contains("<i>"), "{none}");
        assert!(none.contains("seam &amp; &lt;i&gt;") && none.contains("#7 · 0.123") && !none.contains("<figure>"), "{none}");
        let thumbs = BTreeMap::from([(p.pair_id.clone(), "p0".to_owned())]);
        let row = pair_row(&p, &thumbs);
        for what in ["original", "edited", "mask"] {
            assert!(row.contains(&format!(r#"src="img/p0-{what}.jpg""#)), "{row}");
        }
        assert_eq!(row.matches("<figure>").count(), 3);
        assert_eq!((opt(None, 2), opt(Some(0.5), 2)), ("-".to_owned(), "0.50".to_owned()));
    }
}
