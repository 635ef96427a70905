//! The simulation's gRPC back end over two replicas, as a Rust client of the headless Service
//! balances (docs/deployment.md): real `clamp-planner serve` processes, each with its own
//! /metrics to say how many plans it answered. Plans are spread over both; a replica drained
//! mid-run (SIGTERM, as at a rolling update) costs the run no plan and gets none after it
//! left; one that comes up mid-run gets plans from then on.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use clamp_domain::planner::Policy;
use clamp_sim::remote::RemotePlanner;
use clamp_sim::{MeasurementSpec, Scenario, run};

const BINARY: &str = env!("CARGO_BIN_EXE_clamp-planner");

/// A `clamp-planner serve` process on 127.0.0.1, killed when dropped.
struct Replica {
    child: Child,
    addr: SocketAddr,
    metrics: SocketAddr,
}

fn free_addr() -> SocketAddr {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
}

impl Replica {
    fn start() -> Self {
        Self::start_on(free_addr())
    }

    /// A replica listening on `addr`.
    fn start_on(addr: SocketAddr) -> Self {
        let metrics = free_addr();
        let child = Command::new(BINARY)
            .args(["serve", "--listen", &addr.to_string()])
            .args(["--metrics-addr", &metrics.to_string()])
            .env("CLAMP_LOG_LEVEL", "warn")
            .stdout(Stdio::null())
            .spawn()
            .expect("serve starts");
        let mut replica = Self {
            child,
            addr,
            metrics,
        };
        let deadline = Instant::now() + Duration::from_secs(30);
        while !replica.serving() {
            // A port taken meanwhile fails the bind: say so, rather than wait or, worse,
            // count another test's server.
            assert_eq!(replica.exit_code(), None, "serve on {addr} exited");
            assert!(Instant::now() < deadline, "{addr} not SERVING within 30 s");
            std::thread::sleep(Duration::from_millis(50));
        }
        replica
    }

    fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    fn serving(&self) -> bool {
        Command::new(BINARY)
            .args(["health", "--addr", &self.addr.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|status| status.success())
    }

    /// `clamp_requests_total` of OK PlanFollowers calls, read from its /metrics.
    fn plans_answered(&self) -> u64 {
        let mut stream = TcpStream::connect(self.metrics).expect("metrics port");
        stream
            .write_all(b"GET /metrics HTTP/1.0\r\nHost: localhost\r\n\r\n")
            .unwrap();
        let mut page = String::new();
        stream.read_to_string(&mut page).unwrap();
        let series = "clamp_requests_total{service=\"clamp.v1.PlannerService\",\
                      rpc=\"PlanFollowers\",code=\"OK\"} ";
        page.lines()
            .find_map(|line| line.strip_prefix(series))
            .map_or(0, |count| count.trim().parse().expect("a count"))
    }

    /// SIGTERM: the server turns NOT_SERVING, sends GOAWAY and drains.
    fn begin_drain(&self) {
        let pid = self.child.id().to_string();
        let sent = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
        assert!(sent.success(), "kill -TERM {pid}");
    }

    /// Its exit code, once it has exited.
    fn exit_code(&mut self) -> Option<i32> {
        let status = self.child.try_wait().unwrap()?;
        Some(status.code().expect("exited, not killed by a signal"))
    }
}

impl Drop for Replica {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn scenario(steps: usize) -> Scenario {
    Scenario {
        steps,
        seed: 31,
        policy: Policy::MeanDistance,
        ..Scenario::table_one(MeasurementSpec::RelativePosition {
            noise: [[0.01, 0.0], [0.0, 0.01]],
        })
    }
}

fn balanced(replicas: &[&Replica]) -> RemotePlanner {
    let urls: Vec<String> = replicas.iter().map(|r| r.url()).collect();
    RemotePlanner::connect_balanced(&urls, Duration::from_secs(30)).unwrap()
}

#[test]
fn plans_are_spread_over_every_replica() {
    let (a, b) = (Replica::start(), Replica::start());
    let s = scenario(200);
    let record = run(&s, &mut balanced(&[&a, &b]), |_| {}).expect("every plan answered");
    let served = [a.plans_answered(), b.plans_answered()];
    // One plan a step.
    assert_eq!(served[0] + served[1], s.steps as u64, "{served:?}");
    // Each call picks one of the two (both idle: a fair coin); 200 tosses under 50 each
    // side happen with probability ~1e-13.
    assert!(served.iter().all(|&n| n >= 50), "{served:?}");
    assert_eq!(record.steps.len(), s.steps + 1);
}

#[test]
fn a_replica_drained_mid_run_costs_the_run_no_plan() {
    let (mut leaving, staying) = (Replica::start(), Replica::start());
    let s = scenario(600);
    let drain_at = 100;
    let mut remote = balanced(&[&leaving, &staying]);
    // The step at which the leaving replica was seen exited. The client must keep calling
    // meanwhile: the server's HTTP/2 graceful shutdown waits for the client to acknowledge
    // its GOAWAY (a PING), which a client runtime not being driven would not do.
    let mut exited_at = None;
    let record = run(&s, &mut remote, |step| {
        if step.step == drain_at {
            assert!(
                leaving.plans_answered() > 0,
                "no plan went to the leaving replica"
            );
            leaving.begin_drain();
        }
        if step.step >= drain_at && exited_at.is_none() && leaving.exit_code().is_some() {
            exited_at = Some(step.step);
        }
    })
    .expect("every plan answered");
    assert_eq!(record.steps.len(), s.steps + 1);
    let deadline = Instant::now() + Duration::from_secs(20);
    let code = loop {
        if let Some(code) = leaving.exit_code() {
            break code;
        }
        assert!(Instant::now() < deadline, "no exit within 20 s of the run");
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(code, 0, "the drained replica's exit code");
    eprintln!(
        "the leaving replica exited {:?} steps after SIGTERM; {} calls sent again",
        exited_at.map(|step| step - drain_at),
        remote.resent()
    );
    // What the health watch does: it took the replica out of the balancer as it turned
    // NOT_SERVING. A static `balance_list` kept picking it after its exit: 232-243 of these
    // ~500 calls failed their first attempt with `tcp connect error` (docs/deployment.md).
    assert!(remote.resent() <= 5, "{} calls sent again", remote.resent());
}

#[test]
fn a_replica_that_comes_up_mid_run_gets_plans() {
    let staying = Replica::start();
    let later = free_addr();
    let urls = [format!("http://{later}"), staying.url()];
    // Nothing listens on `later` yet; the other replica answers.
    let mut remote = RemotePlanner::connect_balanced(&urls, Duration::from_secs(30)).unwrap();
    let s = scenario(400);
    let mut joined = None;
    let record = run(&s, &mut remote, |step| {
        if step.step == 100 {
            joined = Some(Replica::start_on(later));
        }
    })
    .expect("every plan answered");
    assert_eq!(record.steps.len(), s.steps + 1);
    let joined = joined.expect("the run reached step 100");
    let served = [staying.plans_answered(), joined.plans_answered()];
    eprintln!(
        "plans answered by the replica there from the start and the one that joined: {served:?}"
    );
    assert_eq!(served[0] + served[1], s.steps as u64, "{served:?}");
    // 300 plans after it joined; it is in the balancer once its health watch says SERVING
    // (a retry every 250 ms while it was down).
    assert!(served[1] >= 50, "{served:?}");
}

/// With every replica gone, a plan fails by its deadline instead of waiting for a replica
/// forever: the balancer, left with none SERVING, waits without a deadline of its own.
#[test]
fn with_no_replica_left_a_plan_fails_by_its_deadline() {
    let (mut a, mut b) = (Replica::start(), Replica::start());
    let urls = [a.url(), b.url()];
    let mut remote = RemotePlanner::connect_balanced(&urls, Duration::from_millis(500)).unwrap();
    let s = scenario(3);
    run(&s, &mut remote, |_| {}).expect("planned while both are up");
    for replica in [&mut a, &mut b] {
        replica.child.kill().unwrap();
        replica.child.wait().unwrap();
    }
    let (done, answer) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = done.send(run(&s, &mut remote, |_| {}).map(|_| ()));
    });
    let result = answer
        .recv_timeout(Duration::from_secs(20))
        .expect("the plan neither answered nor failed within 20 s");
    let error = result.expect_err("no replica is left to plan").to_string();
    // DEADLINE_EXCEEDED once both have left the balancer; UNAVAILABLE if every attempt
    // still found a dead one in it.
    assert!(
        error.contains("DeadlineExceeded") || error.contains("Unavailable"),
        "{error}"
    );
}
