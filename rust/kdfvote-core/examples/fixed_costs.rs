//! Where a vote's time goes: `cargo run --release --example fixed_costs` (one thread, the
//! fastest of many runs of each stage).
//! Times the stages of `vote` on 16 noisy 256 × 256 fields and a 15 000-pixel mask.

use kdfvote_core::hypotheses::triplet_hypotheses;
use kdfvote_core::preemptive::{preemptive_winner, stride_order};
use kdfvote_core::rng::{sample_without_replacement, triplets, Purpose, Stream};
use kdfvote_core::{vote, FieldShape, Point, Strategy, VoteParams};
use std::time::Instant;

fn min_ms(mut f: impl FnMut(), repeats: usize) -> f64 {
    f();
    let mut t: Vec<f64> = (0..repeats)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    // The minimum: on a shared virtual machine it is the stablest estimate of the work itself.
    t[0]
}

fn main() {
    let (k, h, w) = (16usize, 256usize, 256usize);
    let mut kdf = vec![0f32; k * h * w];
    let mut mask = vec![0u8; h * w];
    for i in 0..h * w {
        let (x, y) = ((i % w) as f64, (i / w) as f64);
        mask[i] = (((x - 128.0).powi(2) + (y - 128.0).powi(2)).sqrt() < 70.0) as u8;
        for j in 0..k {
            let (kx, ky) = (10.0 + 15.0 * j as f64, 240.0 - 13.0 * j as f64);
            let noise = ((i * 2654435761 + j * 40503) % 1000) as f64 / 1000.0 - 0.5;
            kdf[j * h * w + i] =
                (((x - kx).powi(2) + (y - ky).powi(2)).sqrt() + noise).abs() as f32;
        }
    }
    let shape = FieldShape {
        batch: 1,
        keypoints: k,
        height: h,
        width: w,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(
            std::env::var("THREADS")
                .ok()
                .and_then(|t| t.parse().ok())
                .unwrap_or(1),
        )
        .build()
        .unwrap();
    if let Some(n) = std::env::args()
        .nth(1)
        .and_then(|a| a.parse::<usize>().ok())
    {
        // `fixed_costs N`: only N preemptive votes, for a profiler
        let p = VoteParams {
            strategy: Strategy::Preemptive,
            ..Default::default()
        };
        pool.install(|| (0..n).for_each(|_| drop(vote(&kdf, &mask, shape, &p).unwrap())));
        return;
    }
    pool.install(|| {
        for (name, nt, st) in [
            ("vote n_triplets=1", 1, Strategy::Exhaustive),
            ("vote 1024 exhaustive", 1024, Strategy::Exhaustive),
            ("vote 1024 preemptive", 1024, Strategy::Preemptive),
        ] {
            let p = VoteParams {
                n_triplets: nt,
                strategy: st,
                ..Default::default()
            };
            let ms = min_ms(|| drop(vote(&kdf, &mask, shape, &p).unwrap()), 61);
            println!("{name:<28} {ms:8.3} ms");
        }
        let object: Vec<u32> = (0..(h * w) as u32)
            .filter(|&i| mask[i as usize] != 0)
            .collect();
        println!("mask pixels {}", object.len());
        let ms = min_ms(
            || {
                for j in 0..k {
                    let mut c = object.clone();
                    sample_without_replacement(
                        &mut c,
                        4096,
                        &Stream::new(0, j as u64, Purpose::Voters),
                    );
                    std::hint::black_box(c);
                }
            },
            21,
        );
        println!("{:<28} {ms:8.3} ms", "16 x sample 4096 voters");
        let mut c = object.clone();
        sample_without_replacement(&mut c, 4096, &Stream::new(0, 0, Purpose::Voters));
        let points: Vec<Point> = c
            .iter()
            .map(|&i| [(i as usize % w) as f64, (i as usize / w) as f64])
            .collect();
        let radii: Vec<f64> = c.iter().map(|&i| kdf[i as usize] as f64).collect();
        let ms = min_ms(
            || {
                for _ in 0..k {
                    let hy: Vec<Point> =
                        triplets(4096, 1024, &Stream::new(0, 0, Purpose::Triplets))
                            .flat_map(|t| triplet_hypotheses(&points, &radii, t))
                            .collect();
                    std::hint::black_box(hy);
                }
            },
            21,
        );
        println!("{:<28} {ms:8.3} ms", "16 x 3072 hypotheses");
        let hyps: Vec<Point> = triplets(4096, 1024, &Stream::new(0, 0, Purpose::Triplets))
            .flat_map(|t| triplet_hypotheses(&points, &radii, t))
            .collect();
        let ms = min_ms(
            || {
                for _ in 0..k {
                    let o = stride_order(4096).unwrap();
                    let p: Vec<Point> = o.iter().map(|&i| points[i]).collect();
                    let r: Vec<f64> = o.iter().map(|&i| radii[i]).collect();
                    std::hint::black_box((p, r));
                }
            },
            21,
        );
        println!("{:<28} {ms:8.3} ms", "16 x stride order");
        let ms = min_ms(
            || {
                for _ in 0..k {
                    std::hint::black_box(
                        kdfvote_core::voters::Voters::new(&points, &radii, 0.4).unwrap(),
                    );
                }
            },
            21,
        );
        println!("{:<28} {ms:8.3} ms", "16 x Voters::new(4096)");
        let ms = min_ms(
            || {
                std::hint::black_box(
                    kdf.iter()
                        .fold(true, |ok, &v| ok & (0.0..f32::INFINITY).contains(&v)),
                );
            },
            21,
        );
        println!("{:<28} {ms:8.3} ms", "validity fold 1M");
        let ms = min_ms(
            || {
                for j in 0..k {
                    let f = &kdf[j * h * w..(j + 1) * h * w];
                    let c: Vec<u32> = object
                        .iter()
                        .copied()
                        .filter(|&i| (f[i as usize] as f64) < 1e9)
                        .collect();
                    std::hint::black_box(c);
                }
            },
            21,
        );
        println!("{:<28} {ms:8.3} ms", "16 x candidate filter");
        let o = stride_order(4096).unwrap();
        let p: Vec<Point> = o.iter().map(|&i| points[i]).collect();
        let r: Vec<f64> = o.iter().map(|&i| radii[i]).collect();
        let ms = min_ms(
            || {
                for _ in 0..k {
                    std::hint::black_box(preemptive_winner(&hyps, &p, &r, 0.4).unwrap());
                }
            },
            21,
        );
        println!("{:<28} {ms:8.3} ms", "16 x preemptive_winner");
        let voters = kdfvote_core::voters::Voters::new(&p, &r, 0.4).unwrap();
        let tight = voters.tight_layout().unwrap();
        let ms = min_ms(
            || {
                for _ in 0..k {
                    std::hint::black_box(voters.tight_layout().unwrap());
                }
            },
            21,
        );
        println!("{:<28} {ms:8.3} ms", "16 x tight layout");
        // The schedule of `preemptive_winner` for 4096 voters: all hypotheses on 64 voters, then
        // a quarter, halving on blocks of 128 down to 48, which get loose counts on every voter.
        for (m, block) in [
            (3072usize, 64usize),
            (768, 128),
            (384, 128),
            (192, 128),
            (96, 128),
        ] {
            let mut out = vec![0i64; m];
            let ms = min_ms(
                || {
                    for _ in 0..k {
                        voters.range_scores(tight.as_ref(), 0..block, &hyps[..m], &mut out);
                    }
                },
                21,
            );
            println!("16 x block {m:5} hyps x {block:3}  {ms:8.3} ms");
        }
        let mut loose = vec![0u32; 48];
        let ms = min_ms(
            || {
                for _ in 0..k {
                    voters.loose_counts(&hyps[..48], &mut loose);
                    std::hint::black_box(&loose);
                }
            },
            21,
        );
        println!("{:<28} {ms:8.3} ms", "16 x 48 loose counts");
    });
}
