//! The forgery harness: a genuine log is edited deliberately, on every channel and every kind
//! of record, and written back by the `mcap` crate's writer (so every CRC, message index, chunk
//! index and statistic is recomputed), once with a summary and once with the summary dropped.
//! Every forgery must fail `audit verify`; the unedited rewrite must pass (so what fails is the
//! edit, not the rewriting). The counts are printed.

mod audit_support;

use audit_support::{Content, Item, genuine_log, read_content, tmp_dir, write_content};
use faultmargin::audit::recover::recover_file;
use faultmargin::audit::verify::verify_file;
use faultmargin::audit::{
    Compression, METADATA_END, METADATA_LINK, METADATA_RUN, TOPIC_DECISION, TOPIC_DIAGNOSTICS,
    TOPIC_FORECAST, TOPIC_INPUT,
};

type Edit = Box<dyn Fn(&mut Content)>;

fn message_mut(c: &mut Content, index: usize) -> (&mut u32, &mut u64, &mut u64, &mut Vec<u8>) {
    match &mut c.items[index] {
        Item::Message {
            sequence,
            log_time,
            publish_time,
            data,
            ..
        } => (sequence, log_time, publish_time, data),
        _ => unreachable!("an index from Content::on"),
    }
}

/// Renumbers the MCAP sequences of `topic` from 0 in file order (what a forger does after a
/// deletion or insertion so the per-channel sequence check cannot see it).
fn renumber(c: &mut Content, topic: &str) {
    for (n, i) in c.on(topic).into_iter().enumerate() {
        *message_mut(c, i).0 = n as u32;
    }
}

fn edits() -> Vec<(String, Edit)> {
    let mut out: Vec<(String, Edit)> = Vec::new();
    for topic in [
        TOPIC_INPUT,
        TOPIC_FORECAST,
        TOPIC_DECISION,
        TOPIC_DIAGNOSTICS,
    ] {
        let t = topic.to_string();
        let pick = |c: &Content, t: &str| {
            let on = c.on(t);
            on[on.len() / 2]
        };
        let tt = t.clone();
        out.push((
            format!("{t}: one payload byte changed"),
            Box::new(move |c| {
                let i = pick(c, &tt);
                let data = message_mut(c, i).3;
                let at = data.len() - 3;
                data[at] ^= 0x01;
            }),
        ));
        let tt = t.clone();
        out.push((
            format!("{t}: log time moved 1 ns"),
            Box::new(move |c| {
                let i = pick(c, &tt);
                *message_mut(c, i).1 += 1;
            }),
        ));
        let tt = t.clone();
        out.push((
            format!("{t}: publish time moved 1 ns"),
            Box::new(move |c| {
                let i = pick(c, &tt);
                *message_mut(c, i).2 += 1;
            }),
        ));
        let tt = t.clone();
        out.push((
            format!("{t}: every log and publish time shifted 1 s"),
            Box::new(move |c| {
                for i in c.on(&tt) {
                    let (_, log, publish, _) = message_mut(c, i);
                    *log += 1_000_000_000;
                    *publish += 1_000_000_000;
                }
            }),
        ));
        let tt = t.clone();
        out.push((
            format!("{t}: one message deleted"),
            Box::new(move |c| {
                let i = pick(c, &tt);
                c.items.remove(i);
            }),
        ));
        let tt = t.clone();
        out.push((
            format!("{t}: one message deleted, sequences renumbered"),
            Box::new(move |c| {
                let i = pick(c, &tt);
                c.items.remove(i);
                renumber(c, &tt);
            }),
        ));
        let tt = t.clone();
        out.push((
            format!("{t}: the last message deleted, sequences renumbered"),
            Box::new(move |c| {
                let i = *c.on(&tt).last().unwrap();
                c.items.remove(i);
                renumber(c, &tt);
            }),
        ));
        let tt = t.clone();
        out.push((
            format!("{t}: one message duplicated, sequences renumbered"),
            Box::new(move |c| {
                let i = pick(c, &tt);
                let copy = c.items[i].clone();
                c.items.insert(i + 1, copy);
                renumber(c, &tt);
            }),
        ));
        let tt = t.clone();
        out.push((
            format!("{t}: two messages swapped, sequences renumbered"),
            Box::new(move |c| {
                // With the next message on the channel, or (a channel with one message) with
                // the record before it.
                let on = c.on(&tt);
                let a = on[on.len() / 2];
                let b = on.get(on.len() / 2 + 1).copied().unwrap_or(a - 1);
                c.items.swap(a, b);
                renumber(c, &tt);
            }),
        ));
        let tt = t.clone();
        out.push((
            format!("{t}: MCAP sequence changed"),
            Box::new(move |c| {
                let i = pick(c, &tt);
                *message_mut(c, i).0 += 1;
            }),
        ));
        let tt = t.clone();
        out.push((
            format!("{t}: channel metadata key added"),
            Box::new(move |c| {
                let id = c.channel_of(&tt);
                c.channels
                    .get_mut(&id)
                    .unwrap()
                    .3
                    .insert("forged".into(), "1".into());
            }),
        ));
        let tt = t.clone();
        out.push((
            format!("{t}: schema text changed"),
            Box::new(move |c| {
                let id = c.channel_of(&tt);
                let sid = c.channels[&id].0;
                c.schemas.get_mut(&sid).unwrap().2.push(b'\n');
            }),
        ));
    }
    let meta = |name: &'static str, key: &'static str, value: &'static str| -> Edit {
        Box::new(move |c| {
            let i = c.metadata_named(name)[0];
            if let Item::Metadata { map, .. } = &mut c.items[i] {
                map.insert(key.into(), value.into());
            }
        })
    };
    out.push((
        "run metadata: scene name changed".into(),
        meta(METADATA_RUN, "scene_name", "forged"),
    ));
    out.push((
        "run metadata: run id changed".into(),
        meta(METADATA_RUN, "run_id", "forged"),
    ));
    out.push((
        "run metadata: a key added".into(),
        meta(METADATA_RUN, "operator", "forged"),
    ));
    out.push((
        "run metadata: format version set to 1".into(),
        meta(METADATA_RUN, "log_format_version", "1"),
    ));
    out.push((
        "run metadata: deleted".into(),
        Box::new(|c| {
            let i = c.metadata_named(METADATA_RUN)[0];
            c.items.remove(i);
        }),
    ));
    out.push((
        "scene: one byte changed, scene_sha256 updated to match".into(),
        Box::new(|c| {
            let mut digest = String::new();
            for it in &mut c.items {
                if let Item::Attachment { data, .. } = it {
                    data[10] ^= 0x01;
                    digest = faultmargin::audit::hex(&faultmargin::msgs::sha256(data));
                }
            }
            let i = c.metadata_named(METADATA_RUN)[0];
            if let Item::Metadata { map, .. } = &mut c.items[i] {
                map.insert("scene_sha256".into(), digest);
            }
        }),
    ));
    out.push((
        "scene: attachment deleted".into(),
        Box::new(|c| c.items.retain(|it| !matches!(it, Item::Attachment { .. }))),
    ));
    out.push((
        "scene: attachment log time changed".into(),
        Box::new(|c| {
            for it in &mut c.items {
                if let Item::Attachment { log_time, .. } = it {
                    *log_time += 1;
                }
            }
        }),
    ));
    out.push((
        "scene: a second attachment added".into(),
        Box::new(|c| {
            let i = c
                .items
                .iter()
                .position(|it| matches!(it, Item::Attachment { .. }))
                .unwrap();
            let copy = c.items[i].clone();
            c.items.insert(i + 1, copy);
        }),
    ));
    let link = |n: usize| move |c: &Content| c.metadata_named(METADATA_LINK)[n];
    out.push((
        "link record: digest changed".into(),
        Box::new(move |c| {
            let i = link(3)(c);
            if let Item::Metadata { map, .. } = &mut c.items[i] {
                let s = map["sha256"].clone();
                let flipped = if s.starts_with('0') { "1" } else { "0" };
                map.insert("sha256".into(), format!("{flipped}{}", &s[1..]));
            }
        }),
    ));
    out.push((
        "link record: deleted".into(),
        Box::new(move |c| {
            let i = link(3)(c);
            c.items.remove(i);
        }),
    ));
    out.push((
        "link record: duplicated".into(),
        Box::new(move |c| {
            let i = link(3)(c);
            let copy = c.items[i].clone();
            c.items.insert(i + 1, copy);
        }),
    ));
    out.push((
        "end record: decision count changed".into(),
        meta(METADATA_END, "decisions", "3"),
    ));
    out.push((
        "end record: deleted".into(),
        Box::new(|c| {
            let i = c.metadata_named(METADATA_END)[0];
            c.items.remove(i);
        }),
    ));
    out.push((
        "end record: the last decision, its forecast, link and end record deleted (a cut)".into(),
        Box::new(|c| {
            let last = *c.on(TOPIC_DECISION).last().unwrap();
            let forecast = *c.on(TOPIC_FORECAST).last().unwrap();
            let end = c.metadata_named(METADATA_END)[0];
            let mut cut: Vec<usize> = vec![last, forecast, last + 1, end];
            cut.sort_unstable();
            for i in cut.into_iter().rev() {
                c.items.remove(i);
            }
        }),
    ));
    out.push((
        "a foreign metadata record added".into(),
        Box::new(|c| {
            c.items.insert(
                5,
                Item::Metadata {
                    name: "operator.note".into(),
                    map: Default::default(),
                },
            );
        }),
    ));
    out.push((
        "header: library changed".into(),
        Box::new(|c| c.library.push_str(" forged")),
    ));
    out.push((
        "metadata and attachments moved after the first decision".into(),
        Box::new(|c| {
            let first = c.on(TOPIC_DECISION)[0];
            let run = c.metadata_named(METADATA_RUN)[0];
            let item = c.items.remove(run);
            c.items.insert(first, item);
        }),
    ));
    out
}

#[test]
fn every_forgery_with_crcs_recomputed_fails_verify() {
    let dir = tmp_dir("audit-forgery");
    let genuine = dir.join("genuine.mcap");
    genuine_log(&genuine, 200, Compression::Zstd);
    verify_file(&genuine).expect("the genuine log verifies");
    let content = read_content(&genuine);

    // Control: the same content rewritten by the crate's writer verifies, so every failure
    // below is the edit's.
    let control = dir.join("control.mcap");
    write_content(&content, &control, true);
    verify_file(&control).expect("an unedited rewrite verifies");
    let control_cut = dir.join("control-nosummary.mcap");
    write_content(&content, &control_cut, false);
    let e = verify_file(&control_cut).unwrap_err().to_string();
    assert!(e.contains("summary"), "{e}");

    let mut tried = 0;
    let mut detected = 0;
    // What recover makes of each forgery: refused, or a log that declares what it dropped.
    let (mut recover_refused, mut recover_declared) = (0, 0);
    let mut recovered_clean = Vec::new();
    // Without a summary every file fails for that alone; count those caught before it.
    let mut detected_before_summary = 0;
    let mut passed = Vec::new();
    for (name, edit) in edits() {
        let mut forged = content.clone();
        edit(&mut forged);
        for summary in [true, false] {
            let path = dir.join(format!("forged-{tried}.mcap"));
            write_content(&forged, &path, summary);
            tried += 1;
            match verify_file(&path) {
                Ok(_) => passed.push(format!("{name} (summary {summary})")),
                Err(e) => {
                    detected += 1;
                    if !e
                        .to_string()
                        .starts_with(&format!("{}: summary section", path.display()))
                    {
                        detected_before_summary += 1;
                    }
                    if summary {
                        let text = e.to_string();
                        let text = text.split_once(": ").map_or(text.as_str(), |p| p.1);
                        eprintln!(
                            "detected: {name}: {}",
                            text.chars().take(150).collect::<String>()
                        );
                        // Recover never re-indexes a forgery into a log that verifies as clean.
                        let out = dir.join(format!("forged-{tried}-recovered.mcap"));
                        match recover_file(&path, &out, Compression::Zstd) {
                            Err(_) => recover_refused += 1,
                            Ok(r) => {
                                let v = verify_file(&out).expect("recover's output verifies");
                                if v.has_end_record || v.recovered.is_none() || r.skipped.is_empty()
                                {
                                    recovered_clean.push(name.clone());
                                } else {
                                    recover_declared += 1;
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    eprintln!(
        "forgeries: {tried} tried ({} edits, with and without summary), {detected} detected ({detected_before_summary} by the data section alone), {} passed verify",
        tried / 2,
        passed.len()
    );
    eprintln!(
        "recover of the {} forgeries with a summary: {recover_refused} refused, \
         {recover_declared} recovered declaring what they dropped, {} recovered as clean",
        tried / 2,
        recovered_clean.len()
    );
    assert!(passed.is_empty(), "forgeries passed verify: {passed:#?}");
    assert!(
        recovered_clean.is_empty(),
        "recover made clean logs of: {recovered_clean:#?}"
    );
    assert!(tried >= 100);
    let _ = std::fs::remove_dir_all(&dir);
}
