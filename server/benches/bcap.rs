//! CurPos round trip over loopback TCP against the simulated DENSO controller:
//! through the full `BcapRobot` handle (channel → actor → socket → simulator →
//! back) and through a bare `Client`, for comparison. Prints p50, p99 and max.
//! Target: p99 ≤ 1 ms. Run with `cargo bench -p tabletcal --bench bcap`.

use std::time::{Duration, Instant};

use protocol::bcap::{Request, Variant};
use tabletcal::robot::client::Client;
use tabletcal::robot::{BcapConfig, BcapRobot, Robot};
use tabletcal::sim::controller::{SimConfig, SimRobot};
use tokio_util::sync::CancellationToken;

const WARMUP: usize = 1_000;
const SAMPLES: usize = 20_000;

fn report(what: &str, mut samples: Vec<Duration>) {
    samples.sort_unstable();
    let at = |q: f64| samples[((samples.len() as f64 * q) as usize).min(samples.len() - 1)];
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    println!(
        "{what:<28} n={:<6} p50 {:7.1} µs   p99 {:7.1} µs   max {:8.1} µs   (target p99 ≤ 1000 µs: {})",
        samples.len(),
        us(at(0.50)),
        us(at(0.99)),
        us(samples[samples.len() - 1]),
        if at(0.99) <= Duration::from_millis(1) {
            "met"
        } else {
            "NOT met"
        }
    );
}

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("tokio runtime");
    rt.block_on(async {
        let shutdown = CancellationToken::new();
        let sim = SimRobot::bind("127.0.0.1:0", SimConfig::default(), shutdown.clone())
            .await
            .expect("bind the simulator");

        let robot = BcapRobot::connect(BcapConfig::new(sim.local_addr().to_string()))
            .await
            .expect("connect");
        let mut samples = Vec::with_capacity(SAMPLES);
        for i in 0..WARMUP + SAMPLES {
            let t = Instant::now();
            robot.current_pose().await.expect("CurPos");
            if i >= WARMUP {
                samples.push(t.elapsed());
            }
        }
        report("BcapRobot::current_pose", samples);
        robot.shutdown().await;

        let stream = tokio::net::TcpStream::connect(sim.local_addr())
            .await
            .expect("connect");
        stream.set_nodelay(true).expect("nodelay");
        let mut client = Client::new(
            stream,
            "sim".into(),
            Duration::from_secs(3),
            Duration::from_secs(3),
        );
        let call = async |c: &mut Client<_>, r: Request| {
            c.call(&r)
                .await
                .map_err(|e| format!("{e:?}"))
                .expect("call")
        };
        let h = |v: Option<Variant>| v.and_then(|v| v.as_i64()).expect("handle") as i32;
        let ctrl = h(call(
            &mut client,
            Request::ControllerConnect {
                name: String::new(),
                provider: "CaoProv.DENSO.VRC".into(),
                machine: "localhost".into(),
                option: String::new(),
            },
        )
        .await);
        let robot = h(call(
            &mut client,
            Request::ControllerGetRobot {
                controller: ctrl,
                name: "Arm".into(),
                option: String::new(),
            },
        )
        .await);
        let curpos = Request::RobotExecute {
            robot,
            command: "CurPos".into(),
            param: Variant::bstr(""),
        };
        let mut samples = Vec::with_capacity(SAMPLES);
        for i in 0..WARMUP + SAMPLES {
            let t = Instant::now();
            call(&mut client, curpos.clone()).await;
            if i >= WARMUP {
                samples.push(t.elapsed());
            }
        }
        report("Client::call(CurPos)", samples);
        sim.shutdown().await;
    });
}
