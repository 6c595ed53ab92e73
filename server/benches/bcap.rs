//! CurPos round trip over loopback TCP against the simulated DENSO controller:
//! through the full `BcapRobot` handle (channel → actor → socket → simulator →
//! back) and through a bare `Client`, for comparison. Prints p50, p99 and max.
//! Target: p99 ≤ 1 ms. Then the halt latency while the main link is stuck in
//! a CurPos the controller keeps alive: from `Robot::halt` to the
//! Robot_Halt arriving at the controller (its own log). Target: ≤ 100 ms.
//! Run with `cargo bench -p tabletcal --bench bcap`.

use std::time::{Duration, Instant};

use protocol::bcap::message::fid;
use protocol::bcap::{Request, Variant};
use tabletcal::robot::client::Client;
use tabletcal::robot::{BcapConfig, BcapRobot, Robot, Speed};
use tabletcal::sim::controller::{Fault, SimConfig, SimEventKind, SimRobot};
use tokio_util::sync::CancellationToken;

const WARMUP: usize = 1_000;
const SAMPLES: usize = 20_000;

const HALT_SAMPLES: usize = 50;

fn report(what: &str, samples: Vec<Duration>) {
    report_against(what, samples, Duration::from_millis(1));
}

fn report_against(what: &str, mut samples: Vec<Duration>, target: Duration) {
    samples.sort_unstable();
    let at = |q: f64| samples[((samples.len() as f64 * q) as usize).min(samples.len() - 1)];
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    println!(
        "{what:<28} n={:<6} p50 {:7.1} µs   p99 {:7.1} µs   max {:8.1} µs   (target p99 ≤ {} µs: {})",
        samples.len(),
        us(at(0.50)),
        us(at(0.99)),
        us(samples[samples.len() - 1]),
        us(target),
        if at(0.99) <= target { "met" } else { "NOT met" }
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
        halt_under_a_stalled_call(&sim).await;
        sim.shutdown().await;
    });
}

/// `HALT_SAMPLES` halts, each while a CurPos on the main link is held back by
/// the controller (keep-alives every 100 ms): the time from `halt()` to the
/// halt's arrival in the controller's log.
async fn halt_under_a_stalled_call(sim: &SimRobot) {
    let robot = BcapRobot::connect(BcapConfig::new(sim.local_addr().to_string()))
        .await
        .expect("connect");
    robot.take_arm().await.expect("TakeArm");
    robot.set_motor(true).await.expect("Motor");
    let mut samples = Vec::with_capacity(HALT_SAMPLES);
    for _ in 0..HALT_SAMPLES {
        let mut target = robot.current_pose().await.expect("CurPos");
        target.z -= 50.0;
        robot
            .start_move(target, Speed::percent(1.0).expect("1 %"))
            .await
            .expect("move");
        let from = sim.events().len();
        sim.inject(Fault::Stall {
            function: Some(fid::ROBOT_EXECUTE),
            delay: Duration::from_millis(400),
            stale: false,
        });
        let stalled = tokio::spawn({
            let r = robot.clone();
            async move { r.current_pose().await }
        });
        while !sim.events()[from..]
            .iter()
            .any(|e| e.function == fid::ROBOT_EXECUTE && e.kind == SimEventKind::Received)
        {
            tokio::time::sleep(Duration::from_micros(200)).await;
        }
        let asked = Instant::now();
        robot.halt().await.expect("halt");
        let arrived = sim.events()[from..]
            .iter()
            .find(|e| e.function == fid::ROBOT_HALT && e.kind == SimEventKind::Received)
            .expect("the halt is in the log")
            .at;
        samples.push(arrived.saturating_duration_since(asked));
        stalled.await.expect("task").expect("the stalled CurPos");
    }
    report_against(
        "halt during a stalled CurPos",
        samples,
        Duration::from_millis(100),
    );
    robot.shutdown().await;
}
