// Scratch (git-excluded): gemm throughput for the network's shapes.
use std::time::Instant;
fn med(mut v: Vec<f64>) -> f64 { v.sort_by(|a,b| a.partial_cmp(b).unwrap()); v[v.len()/2] }
// C[m,n] = A[m,k] * B[k,n], A given by (ptr, rs, cs), B likewise.
fn run(name: &str, m: usize, n: usize, k: usize, at: bool, bt: bool, par: gemm::Parallelism) -> f64 {
    let a = vec![0.5f32; m * k]; let b = vec![0.25f32; k * n]; let mut c = vec![0f32; m * n];
    let (ars, acs) = if at { (1isize, m as isize) } else { (k as isize, 1) };
    let (brs, bcs) = if bt { (1isize, k as isize) } else { (n as isize, 1) };
    let mut v = vec![];
    for _ in 0..12 {
        let s = Instant::now();
        unsafe { gemm::gemm(m, n, k, c.as_mut_ptr(), 1, n as isize, false, a.as_ptr(), acs, ars, b.as_ptr(), bcs, brs, 0.0, 1.0, false, false, false, par); }
        v.push(s.elapsed().as_secs_f64() * 1e3);
    }
    let ms = med(v);
    println!("{name:10} m={m:6} n={n:5} k={k:6} {ms:7.2} ms {:6.0} GFLOP/s", 2.0 * (m * n * k) as f64 / ms / 1e6);
    ms
}
fn main() {
    for k in [12800usize, 51200] { for ch in [512usize, 2048, 1<<30] { dw_split(256, 32, k, ch); dw_split(512, 64, k/5*81/80, ch); } }
    for b in [32usize, 128] {
        let p = gemm::Parallelism::Rayon(2);
        let mut tot = 0.0;
        println!("batch {b}");
        tot += run("c1 fwd", b*400, 32, 256, false, false, p);
        run("c1 fwd^T", 32, b*400, 256, false, false, p);
        tot += run("c2 fwd", b*81, 64, 512, false, false, p);
        tot += run("c3 fwd", b*49, 64, 576, false, false, p);
        tot += run("fc1 fwd", b, 512, 3136, false, false, p);
        let f = tot;
        tot += run("c1 dW", 256, 32, b*400, true, false, p);
        tot += run("c2 dW", 512, 64, b*81, true, false, p);
        tot += run("c2 dX", b*81, 512, 64, false, true, p);
        tot += run("c3 dW", 576, 64, b*49, true, false, p);
        tot += run("c3 dX", b*49, 576, 64, false, true, p);
        tot += run("fc1 dW", 3136, 512, b, true, false, p);
        tot += run("fc1 dX", b, 3136, 512, false, true, p);
        println!("fwd {f:.1} ms  update est {:.1} ms", tot + f);
    }
}
// dW[m,n] = A^T B, A [k,m], B [k,n] row-major; k split over 2 threads in chunks.
pub fn dw_split(m: usize, n: usize, k: usize, chunk: usize) -> f64 {
    let a = vec![0.5f32; m * k]; let b = vec![0.25f32; k * n];
    let mut v = vec![];
    for _ in 0..12 {
        let s = Instant::now();
        let half = k / 2;
        let part = |lo: usize, hi: usize| {
            let mut c = vec![0f32; m * n];
            let mut r = lo;
            while r < hi {
                let kk = chunk.min(hi - r);
                unsafe { gemm::gemm(m, n, kk, c.as_mut_ptr(), 1, n as isize, r > lo, a.as_ptr().add(r * m), m as isize, 1, b.as_ptr().add(r * n), 1, n as isize, 1.0, 1.0, false, false, false, gemm::Parallelism::None); }
                r += kk;
            }
            c
        };
        let (c0, c1) = rayon::join(|| part(0, half), || part(half, k));
        let _c: Vec<f32> = c0.iter().zip(&c1).map(|(x, y)| x + y).collect();
        v.push(s.elapsed().as_secs_f64() * 1e3);
    }
    let ms = med(v);
    println!("dW split m={m} n={n} k={k} chunk={chunk} {ms:.2} ms {:.0} GFLOP/s", 2.0 * (m * n * k) as f64 / ms / 1e6);
    ms
}
