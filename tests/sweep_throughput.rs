//! Throughput of the sweep backends, printed, never asserted (a benchmark, not
//! a test: it is `#[ignore]`d so that `cargo test` stays fast and untimed).
//!
//! Run with
//! `WGPU_BACKEND=vulkan WGPU_ADAPTER_NAME=llvmpipe cargo test --release --test sweep_throughput -- --ignored --nocapture`
//! (`RIDESWEEP_BENCH_POINTS` overrides the number of points).
use ridesweep::sweep::gpu::bench::{bench_backend, synthetic_ride, synthetic_system, BenchBackend};
use ridesweep::sweep::gpu::{AdapterSelection, GpuContext, Precision};
use ridesweep::sweep::metrics::MetricSpec;

fn points(default: u64) -> u64 {
    std::env::var("RIDESWEEP_BENCH_POINTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn report(r: &ridesweep::sweep::gpu::bench::BenchResult, what: &str) {
    println!(
        "{what:<28} {:<44} {:>10} points {:>8.3} s {:>12.0} points/s (stable {:.0} %)",
        r.backend,
        r.points,
        r.seconds,
        r.points_per_second,
        100.0 * r.stable_fraction
    );
}

#[test]
#[ignore]
fn throughput() {
    let eigen_only = MetricSpec {
        eigenvalues: false,
        ride: None,
        max_qr_iterations: 180,
    };
    let ride = MetricSpec {
        eigenvalues: false,
        ride: Some(synthetic_ride(4, 2, 256)),
        max_qr_iterations: 180,
    };
    let sys = synthetic_system(6, 4, 3, 7);
    let only = std::env::var("RIDESWEEP_BENCH_ONLY").unwrap_or_default();
    if only.is_empty() || only.contains("cpu") {
        let r = bench_backend(BenchBackend::Cpu, &sys, &eigen_only, points(400_000)).unwrap();
        report(&r, "6 states, eigen only");
        let r = bench_backend(BenchBackend::Cpu, &sys, &ride, points(400_000) / 20).unwrap();
        report(&r, "6 states, ride 256 f");
    }
    let mut ctx = match GpuContext::new(AdapterSelection::Default) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("SKIPPED GPU: {e}");
            return;
        }
    };
    if let Ok(wg) = std::env::var("RIDESWEEP_BENCH_WG") {
        ctx.set_workgroup_size(wg.parse().unwrap_or(64));
    }
    if let Ok(c) = std::env::var("RIDESWEEP_BENCH_CHUNK") {
        ctx.set_chunk_points(c.parse().unwrap_or(1 << 16));
    }
    let mut precisions = vec![Precision::F32];
    if ctx.supports_f64() {
        precisions.push(Precision::F64);
    }
    for precision in precisions {
        if !only.is_empty() && !only.contains(precision.name()) {
            continue;
        }
        let backend = BenchBackend::Gpu {
            ctx: &mut ctx,
            precision,
        };
        let r = bench_backend(backend, &sys, &eigen_only, points(1_000_000)).unwrap();
        report(&r, "6 states, eigen only");
        let backend = BenchBackend::Gpu {
            ctx: &mut ctx,
            precision,
        };
        let r = bench_backend(backend, &sys, &ride, points(1_000_000) / 5).unwrap();
        report(&r, "6 states, ride 256 f");
    }
}
