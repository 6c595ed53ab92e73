//! The daemon's tablet WebSocket over real loopback sockets, driven by the
//! simulated tablet (`tabletcal::sim::tablet::SimTablet`) and by raw frames.

use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use harness::daemon::TestDaemon;
use harness::within;
use protocol::layout::Screen;
use protocol::tablet::{
    ContactPoint, DaemonMessage, ErrorCode, Hello, PROTOCOL_VERSION, PageMessage, Phase,
    PointerType,
};
use tabletcal::daemon::Config;
use tabletcal::http::{Access, Limits, Tokens};
use tabletcal::sim::tablet::{SimTablet, SimTabletError};
use tokio_tungstenite::tungstenite::{self, Message};

const LIMIT: Duration = Duration::from_secs(10);

async fn tablet(d: &TestDaemon) -> SimTablet {
    within(
        LIMIT,
        "the tablet to connect",
        SimTablet::connect(&d.ws("/ws/tablet"), SimTablet::surface_pro_7_hello()),
    )
    .await
    .expect("tablet connects")
}

#[tokio::test]
async fn a_pen_touch_comes_back_as_delta_in_px_and_mm_to_page_and_subscribers() {
    let d = TestDaemon::start(Config::default()).await.unwrap();
    let mut t = tablet(&d).await;
    assert_eq!(t.welcome().protocol, PROTOCOL_VERSION);
    assert_eq!(t.show().unwrap().phase, Phase::Capture);

    let status = d.hub.status();
    assert_eq!(status.tablets.len(), 1);
    assert_eq!(status.tablets[0].hello.device_pixel_ratio, 2.0);
    assert_eq!(status.tablets[0].id, t.welcome().tablet_id);

    let mut touches = d.hub.subscribe();
    d.hub.set_phase(Phase::Touch);
    d.hub.set_active_landmark(Some(4)).unwrap();
    within(
        LIMIT,
        "the page to be told",
        t.show_until("landmark 4 in touch phase", |s| {
            s.phase == Phase::Touch && s.active_landmark == Some(4)
        }),
    )
    .await
    .unwrap();

    // Landmark 4 of the paper's grid is at (720, 350).
    let ack = within(LIMIT, "the ack", t.touch(721.25, 348.5))
        .await
        .unwrap();
    let delta = ack.delta.expect("a landmark is active");
    let k = Screen::SURFACE_PRO_7.mm_per_css_px();
    assert_eq!((delta.landmark_id, delta.dx, delta.dy), (4, 1.25, -1.5));
    assert_eq!((delta.dx_mm, delta.dy_mm), (1.25 * k, -1.5 * k));
    let touch = within(LIMIT, "the touch event", touches.recv())
        .await
        .unwrap();
    assert_eq!(touch.delta, Some(delta));
    assert_eq!((touch.contact.x, touch.contact.y), (721.25, 348.5));
    assert_eq!(touch.pointer_type, PointerType::Pen);

    t.close().await.unwrap();
    d.wait_for_tablets(0, LIMIT, "the hub to forget the tablet")
        .await;
    assert!(d.hub.status().tablets.is_empty());
}

#[tokio::test]
async fn mouse_and_touch_contacts_are_refused_by_default_with_a_typed_error() {
    let d = TestDaemon::start(Config::default()).await.unwrap();
    let mut t = tablet(&d).await;
    let mut touches = d.hub.subscribe();
    for pointer in [PointerType::Mouse, PointerType::Touch] {
        let point = ContactPoint {
            x: 400.0,
            y: 150.0,
            pressure: 0.5,
            timestamp_ms: 0.0,
        };
        match within(LIMIT, "the reply", t.contact(pointer, point)).await {
            Err(SimTabletError::Rejected(e)) => assert_eq!(e.code, ErrorCode::InputIgnored),
            other => panic!("{pointer:?} was not refused: {other:?}"),
        }
    }
    assert!(touches.try_recv().is_err(), "no touch was published");
}

#[tokio::test]
async fn unknown_and_malformed_messages_get_typed_errors_and_the_connection_stays() {
    let d = TestDaemon::start(Config::default()).await.unwrap();
    let mut t = tablet(&d).await;
    for (text, code) in [
        (r#"{"type":"dance"}"#, ErrorCode::UnknownType),
        ("not json", ErrorCode::Malformed),
        (r#"{"type":"contact","seq":1}"#, ErrorCode::Malformed),
    ] {
        t.send_text(text).await.unwrap();
        let reply = within(
            LIMIT,
            "the error reply",
            t.recv_until("an error", |m| matches!(m, DaemonMessage::Error(_))),
        )
        .await
        .unwrap();
        let DaemonMessage::Error(e) = reply else {
            unreachable!()
        };
        assert_eq!(e.code, code, "{text}: {}", e.message);
    }
    t.send_raw(Message::Binary(vec![1, 2, 3].into()))
        .await
        .unwrap();
    let reply = t
        .recv_until("an error", |m| matches!(m, DaemonMessage::Error(_)))
        .await
        .unwrap();
    assert!(matches!(reply, DaemonMessage::Error(e) if e.code == ErrorCode::BinaryNotSupported));
    // Still connected and measuring.
    let ack = within(LIMIT, "an ack", t.touch(1.0, 2.0)).await.unwrap();
    assert_eq!(ack.delta, None);
}

/// Connects with `hello` and expects the daemon to refuse: an error frame with
/// `code`, or a close frame whose reason mentions `reason`.
async fn assert_refused(d: &TestDaemon, hello: Hello, code: ErrorCode, reason: &str) {
    let err = within(
        LIMIT,
        "the refusal",
        SimTablet::connect(&d.ws("/ws/tablet"), hello),
    )
    .await
    .unwrap_err();
    match err {
        SimTabletError::Rejected(e) => assert_eq!(e.code, code),
        SimTabletError::Closed(Some(r)) => assert!(r.contains(reason), "{r}"),
        other => panic!("unexpected {other:?}"),
    }
}

#[tokio::test]
async fn a_message_before_hello_or_a_wrong_version_is_refused_with_a_reason() {
    let d = TestDaemon::start(Config::default()).await.unwrap();
    // A contact first.
    let (mut ws, _) = within(
        LIMIT,
        "the WebSocket",
        tokio_tungstenite::connect_async(d.ws("/ws/tablet")),
    )
    .await
    .unwrap();
    ws.send(Message::Text(
        include_str!("../../fixtures/tablet/contact.json").into(),
    ))
    .await
    .unwrap();
    let (code, reason) = within(LIMIT, "the refusal", error_then_close(&mut ws)).await;
    assert_eq!(code, ErrorCode::HelloRequired);
    assert!(reason.contains("hello"), "{reason}");

    // Another protocol version.
    let mut hello: Hello = SimTablet::surface_pro_7_hello();
    hello.protocol = PROTOCOL_VERSION + 1;
    assert_refused(&d, hello, ErrorCode::UnsupportedVersion, "version").await;
    assert!(d.hub.status().tablets.is_empty());
}

async fn error_then_close(
    ws: &mut tokio_tungstenite::WebSocketStream<
        tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>,
    >,
) -> (ErrorCode, String) {
    let mut code = None;
    while let Some(msg) = ws.next().await {
        match msg.unwrap() {
            Message::Text(t) => {
                if let DaemonMessage::Error(e) = DaemonMessage::decode(t.as_str()).unwrap() {
                    code = Some(e.code);
                }
            }
            Message::Close(frame) => {
                let reason = frame
                    .map(|f| f.reason.as_str().to_owned())
                    .unwrap_or_default();
                return (code.expect("an error message before the close"), reason);
            }
            _ => {}
        }
    }
    panic!("the daemon dropped the connection without a close frame");
}

#[tokio::test]
async fn oversized_messages_end_the_connection_and_the_daemon_keeps_serving() {
    let d = TestDaemon::start(Config::default()).await.unwrap();
    let mut t = tablet(&d).await;
    let huge = format!(
        r#"{{"type":"hello","pad":"{}"}}"#,
        "x".repeat(Limits::default().max_message_bytes)
    );
    t.send_text(&huge).await.unwrap();
    let end = within(LIMIT, "the connection to end", t.recv()).await;
    assert!(end.is_err(), "an oversized frame was answered: {end:?}");
    // A new tablet is served as before.
    let mut t2 = tablet(&d).await;
    within(LIMIT, "an ack", t2.touch(5.0, 5.0)).await.unwrap();
}

#[tokio::test]
async fn tablets_beyond_the_limit_are_refused_with_a_reason() {
    let config = Config {
        limits: Limits {
            max_tablets: 1,
            ..Limits::default()
        },
        ..Config::default()
    };
    let d = TestDaemon::start(config).await.unwrap();
    let _first = tablet(&d).await;
    assert_refused(
        &d,
        SimTablet::surface_pro_7_hello(),
        ErrorCode::TooManyTablets,
        "too many",
    )
    .await;
}

#[tokio::test]
async fn lan_mode_refuses_requests_and_websockets_without_the_token() {
    let config = Config {
        access: Access::Tokens(Tokens::new("op-token", "tab-token")),
        ..Config::default()
    };
    let d = TestDaemon::start(config).await.unwrap();
    // Every request has a deadline.
    let client = reqwest::Client::builder().timeout(LIMIT).build().unwrap();
    for path in ["/", "/tablet", "/tablet.js", "/api/status"] {
        let res = client.get(d.http(path)).send().await.unwrap();
        assert_eq!(res.status(), reqwest::StatusCode::UNAUTHORIZED, "{path}");
    }
    let res = client
        .get(d.http("/tablet?token=tab-token"))
        .send()
        .await
        .unwrap();
    assert_eq!(res.status(), reqwest::StatusCode::OK);

    let refusal = |url: String| {
        within(
            LIMIT,
            "the WebSocket refusal",
            tokio_tungstenite::connect_async(url),
        )
    };
    match refusal(d.ws("/ws/tablet")).await {
        Err(tungstenite::Error::Http(res)) => assert_eq!(res.status(), 401),
        other => panic!("a websocket without a token was not refused: {other:?}"),
    }
    match refusal(d.ws("/ws/tablet?token=nope")).await {
        Err(tungstenite::Error::Http(res)) => assert_eq!(res.status(), 401),
        other => panic!("a websocket with a wrong token was not refused: {other:?}"),
    }
    let mut t = within(
        LIMIT,
        "the tablet to connect with its token",
        SimTablet::connect(
            &d.ws("/ws/tablet?token=tab-token"),
            SimTablet::surface_pro_7_hello(),
        ),
    )
    .await
    .unwrap();
    within(LIMIT, "an ack", t.touch(400.0, 150.0))
        .await
        .unwrap();
}

#[tokio::test]
async fn an_open_daemon_refuses_a_network_address() {
    // 0.0.0.0 is bindable without any network; the daemon must not serve it open.
    let listener = tokio::net::TcpListener::bind("0.0.0.0:0").await.unwrap();
    let err = tabletcal::daemon::run(
        Config::default(),
        listener,
        tokio_util::sync::CancellationToken::new(),
    )
    .await
    .unwrap_err();
    assert!(
        matches!(err, tabletcal::daemon::DaemonError::OpenOnNetwork(_)),
        "{err}"
    );
}

#[tokio::test]
async fn shutdown_closes_tablet_sessions_with_a_reason_and_stops_serving() {
    let mut d = TestDaemon::start(Config::default()).await.unwrap();
    let mut t = tablet(&d).await;
    d.shutdown.cancel();
    match within(LIMIT, "the close", t.recv()).await {
        Err(SimTabletError::Closed(Some(reason))) => {
            assert!(reason.contains("shutting down"), "{reason}")
        }
        other => panic!("expected a close frame, got {other:?}"),
    }
    within(LIMIT, "the daemon to stop", &mut d.task)
        .await
        .unwrap()
        .unwrap();
}

#[tokio::test]
async fn a_repeated_hello_updates_the_tablets_metrics() {
    let d = TestDaemon::start(Config::default()).await.unwrap();
    let mut t = tablet(&d).await;
    let mut hello = SimTablet::surface_pro_7_hello();
    hello.device_pixel_ratio = 1.5;
    hello.viewport.width = 1824.0;
    t.send(&PageMessage::Hello(hello)).await.unwrap();
    // The contact's ack comes after the hello was handled (one session, in order).
    within(LIMIT, "an ack", t.touch(1.0, 1.0)).await.unwrap();
    let info = &d.hub.status().tablets[0];
    assert_eq!(
        (info.hello.device_pixel_ratio, info.hello.viewport.width),
        (1.5, 1824.0)
    );
    assert_eq!(info.contacts, 1);
}

mod serve_flags {
    use clap::Parser;
    use protocol::layout::{GridOrder, Layout, Screen};
    use protocol::tablet::{InputFilter, LandmarkSize};
    use tabletcal::cli::serve::Args;
    use tabletcal::cli::{Cli, Command, run};

    fn args(flags: &[&str]) -> Args {
        let cli = Cli::try_parse_from(["tabletcal", "serve"].iter().chain(flags)).unwrap();
        match cli.command {
            Command::Serve(a) => a,
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn defaults_are_the_papers_setup_on_loopback() {
        let a = args(&[]);
        assert_eq!(a.listen, "127.0.0.1:8080".parse().unwrap());
        let c = a.to_config().unwrap();
        assert_eq!(c, tabletcal::daemon::Config::default());
        // The paper's set-up, written out (Sato 2023: a 3×3 grid at x ∈ {400,
        // 720, 1040}, y ∈ {150, 350, 550} CSS px in snake order; s = 2, PPI =
        // 267, so k = 0.190262 mm per CSS px; one-CSS-px landmarks, the pen).
        let ids_and_places: Vec<(u32, f64, f64)> = c
            .layout
            .landmarks
            .iter()
            .map(|l| (l.id, l.x, l.y))
            .collect();
        assert_eq!(
            ids_and_places,
            [
                (0, 400.0, 150.0),
                (1, 720.0, 150.0),
                (2, 1040.0, 150.0),
                (3, 1040.0, 350.0),
                (4, 720.0, 350.0),
                (5, 400.0, 350.0),
                (6, 400.0, 550.0),
                (7, 720.0, 550.0),
                (8, 1040.0, 550.0),
            ]
        );
        assert_eq!((c.screen.ppi, c.screen.device_pixel_ratio), (267.0, 2.0));
        assert!((c.screen.mm_per_css_px() - 0.190262).abs() < 5e-7);
        assert_eq!(c.landmark_size, LandmarkSize::CssPixel);
        assert_eq!(c.input, InputFilter::PEN_ONLY);
        assert!(matches!(c.access, tabletcal::http::Access::Open));
    }

    #[test]
    fn grid_screen_and_input_flags_reach_the_config() {
        let c = args(&[
            "--grid-x",
            "100,300,500,700",
            "--grid-y",
            "50,250",
            "--grid-order",
            "row-major",
            "--tablet-ppi",
            "96",
            "--tablet-dpr",
            "1",
            "--device-pixel-landmarks",
            "--accept-mouse",
            "--max-tablets",
            "2",
        ])
        .to_config()
        .unwrap();
        assert_eq!(
            c.layout,
            Layout::grid(
                &[100.0, 300.0, 500.0, 700.0],
                &[50.0, 250.0],
                GridOrder::RowMajor
            )
        );
        assert_eq!(
            c.screen,
            Screen {
                ppi: 96.0,
                device_pixel_ratio: 1.0
            }
        );
        assert_eq!(c.landmark_size, LandmarkSize::DevicePixel);
        assert_eq!(
            c.input,
            InputFilter {
                pen: true,
                touch: false,
                mouse: true
            }
        );
        assert_eq!(c.limits.max_tablets, 2);
    }

    #[test]
    fn a_layout_file_is_read() {
        let path = harness::fixture("tablet/layout-paper.json");
        let c = args(&["--layout", path.to_str().unwrap()])
            .to_config()
            .unwrap();
        assert_eq!(c.layout, Layout::paper());
    }

    #[test]
    fn bad_flags_and_files_exit_with_status_2() {
        let missing = harness::fixture("tablet/no-such-layout.json");
        let broken = harness::fixture("tablet/hello.json");
        for flags in [
            vec!["--tablet-ppi", "0"],
            vec!["--tablet-dpr=-2"],
            vec!["--grid-x", "100", "--grid-y=-5"],
            vec!["--layout", missing.to_str().unwrap()],
            vec!["--layout", broken.to_str().unwrap()],
        ] {
            let cli = Cli::try_parse_from(["tabletcal", "serve"].iter().chain(&flags)).unwrap();
            let mut out = Vec::new();
            assert_eq!(
                run(cli, &mut out),
                std::process::ExitCode::from(tabletcal::cli::EXIT_BAD_INPUT),
                "{flags:?}"
            );
        }
    }
}
