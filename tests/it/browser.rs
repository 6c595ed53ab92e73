//! The real tablet page (`web/tablet.*`, served by the daemon) in headless
//! Chromium at devicePixelRatio 2: what it draws, device pixel by device pixel,
//! and what it reports when a pen (or a mouse) comes down.

use std::collections::BTreeSet;
use std::time::Duration;

use harness::browser::Browser;
use harness::daemon::TestDaemon;
use harness::within;
use protocol::layout::Screen;
use protocol::tablet::{Draw, LandmarkSize, Phase, PointerType};
use serde_json::json;
use tabletcal::daemon::Config;

const LIMIT: Duration = Duration::from_secs(30);
const WIDTH: u32 = 1368;
const HEIGHT: u32 = 912;

/// A pixel the camera's blob finder would call dark.
fn is_dark(p: &image::Rgba<u8>) -> bool {
    let [r, g, b, _] = p.0;
    (u32::from(r) + u32::from(g) + u32::from(b)) / 3 < 128
}

/// Opens the tablet page of `d` at ratio 2 and waits until it shows `phase`.
pub(crate) async fn open_page(d: &TestDaemon) -> Browser {
    let mut b = within(LIMIT, "Chromium to start", Browser::launch())
        .await
        .expect("headless Chromium starts (see harness::browser for how to install it)");
    b.call(
        "Emulation.setDeviceMetricsOverride",
        json!({ "width": WIDTH, "height": HEIGHT, "deviceScaleFactor": 2, "mobile": false }),
    )
    .await
    .unwrap();
    b.call("Page.enable", json!({})).await.unwrap();
    // Network events carry the page's WebSocket frames, checked against the goldens.
    b.call("Network.enable", json!({})).await.unwrap();
    b.call("Page.navigate", json!({ "url": d.http("/tablet") }))
        .await
        .unwrap();
    d.wait_for_tablets(1, LIMIT, "the page to connect").await;
    b.wait_for(
        &format!(
            "document.documentElement.dataset.phase === 'capture' && \
             document.documentElement.dataset.canvas === '{}x{}'",
            WIDTH * 2,
            HEIGHT * 2
        ),
        LIMIT,
    )
    .await
    .unwrap();
    b
}

/// The dark device pixels of a screenshot.
fn dark_pixels(shot: &image::RgbaImage) -> BTreeSet<(u32, u32)> {
    shot.enumerate_pixels()
        .filter(|(_, _, p)| is_dark(p))
        .map(|(x, y, _)| (x, y))
        .collect()
}

#[tokio::test]
async fn page_draws_each_landmark_as_one_css_pixel_and_nothing_else() {
    let d = TestDaemon::start(Config::default()).await.unwrap();
    let mut b = open_page(&d).await;

    // The hello the page sent passed the daemon's strict decoder.
    let status = d.hub.status();
    let hello = &status.tablets[0].hello;
    assert_eq!(hello.device_pixel_ratio, 2.0);
    assert_eq!(
        (hello.viewport.width, hello.viewport.height),
        (1368.0, 912.0)
    );
    assert_eq!(hello.page_version, tabletcal::http::assets::PAGE_VERSION);

    let shot = b.screenshot().await.unwrap();
    assert_eq!(shot.dimensions(), (WIDTH * 2, HEIGHT * 2));
    // Each landmark at CSS (x, y) is the 2×2 device-pixel square centred there:
    // device columns 2x−1 and 2x, rows 2y−1 and 2y; every other pixel is white.
    let mut expected = BTreeSet::new();
    for l in &status.show.layout.landmarks {
        let (x, y) = (l.x as u32 * 2, l.y as u32 * 2);
        for (px, py) in [(x - 1, y - 1), (x, y - 1), (x - 1, y), (x, y)] {
            assert_eq!(
                shot.get_pixel(px, py).0,
                [0, 0, 0, 255],
                "landmark {} at ({px}, {py})",
                l.id
            );
            expected.insert((px, py));
        }
    }
    assert_eq!(dark_pixels(&shot), expected);
    let not_white = shot
        .enumerate_pixels()
        .filter(|(x, y, p)| !expected.contains(&(*x, *y)) && p.0 != [255, 255, 255, 255])
        .count();
    assert_eq!(
        not_white, 0,
        "the capture phase shows the landmarks and nothing else"
    );
    b.close().await.unwrap();
}

/// The dark device pixels of landmarks drawn as one CSS px at ratio 2.
fn squares_of(d: &TestDaemon, ids: &[u32]) -> BTreeSet<(u32, u32)> {
    d.hub
        .show()
        .layout
        .landmarks
        .iter()
        .filter(|l| ids.contains(&l.id))
        .flat_map(|l| {
            let (x, y) = (l.x as u32 * 2, l.y as u32 * 2);
            [(x - 1, y - 1), (x, y - 1), (x - 1, y), (x, y)]
        })
        .collect()
}

#[tokio::test]
async fn the_page_paints_each_capture_page_and_says_when_it_is_shown() {
    let d = TestDaemon::start(Config::default()).await.unwrap();
    let mut b = open_page(&d).await;
    let limit = Duration::from_secs(10);
    for (draw, ids) in [
        (Draw::Blank, vec![]),
        (Draw::Only(vec![1, 3, 5, 7]), vec![1, 3, 5, 7]),
        (Draw::Only(vec![8]), vec![8]),
        (Draw::All, (0..9).collect()),
    ] {
        // The hub returns once the page has reported the pattern painted: the
        // screenshot after it shows exactly that page.
        let seq = within(
            LIMIT,
            "the page to paint",
            d.hub.show_pattern(draw.clone(), limit),
        )
        .await
        .unwrap();
        assert_eq!(d.hub.status().tablets[0].shown, Some(seq));
        let shot = b.screenshot().await.unwrap();
        assert_eq!(dark_pixels(&shot), squares_of(&d, &ids), "{draw:?}");
    }
    b.close().await.unwrap();
}

#[tokio::test]
async fn device_pixel_landmarks_are_one_device_pixel() {
    let config = Config {
        landmark_size: LandmarkSize::DevicePixel,
        ..Config::default()
    };
    let d = TestDaemon::start(config).await.unwrap();
    let mut b = open_page(&d).await;
    let shot = b.screenshot().await.unwrap();
    // A one-pixel square cannot be centred on the boundary at 2x: it starts at
    // round(2x − 0.5) = 2x.
    let expected: BTreeSet<(u32, u32)> = d
        .hub
        .show()
        .layout
        .landmarks
        .iter()
        .map(|l| (l.x as u32 * 2, l.y as u32 * 2))
        .collect();
    assert_eq!(dark_pixels(&shot), expected);
    b.close().await.unwrap();
}

#[tokio::test]
async fn pen_contacts_arrive_at_the_exact_css_position_and_mouse_clicks_are_ignored() {
    let d = TestDaemon::start(Config::default()).await.unwrap();
    let mut b = open_page(&d).await;
    let mut touches = d.hub.subscribe();
    d.hub.set_phase(Phase::Touch);
    d.hub.set_active_landmark(Some(4)).unwrap();
    b.wait_for("document.documentElement.dataset.phase === 'touch'", LIMIT)
        .await
        .unwrap();

    let k = Screen::SURFACE_PRO_7.mm_per_css_px();
    let mut sent = 0;
    for (x, y) in [
        (721.25, 348.5),
        (720.0, 350.0),
        (400.5, 150.75),
        (1039.0, 551.0),
    ] {
        // A mouse click first: the page must not report it, so the next touch
        // the daemon publishes is the pen's.
        b.tap(x + 30.0, y + 30.0, "mouse").await.unwrap();
        b.tap(x, y, "pen").await.unwrap();
        sent += 1;
        let touch = within(LIMIT, "the pen touch", touches.recv())
            .await
            .unwrap();
        assert_eq!(touch.pointer_type, PointerType::Pen);
        assert_eq!((touch.contact.x, touch.contact.y), (x, y), "contact {sent}");
        assert!(touch.contact.pressure > 0.0, "{touch:?}");
        let delta = touch.delta.expect("landmark 4 is active");
        assert_eq!(
            (delta.landmark_id, delta.dx, delta.dy),
            (4, x - 720.0, y - 350.0)
        );
        assert_eq!(
            (delta.dx_mm, delta.dy_mm),
            ((x - 720.0) * k, (y - 350.0) * k)
        );
    }
    // The page sent exactly the pen contacts, and the daemon counted exactly those.
    b.wait_for(
        &format!("document.documentElement.dataset.sent === '{sent}'"),
        LIMIT,
    )
    .await
    .unwrap();
    assert_eq!(d.hub.status().tablets[0].contacts, sent);
    assert!(touches.try_recv().is_err(), "no mouse click was reported");

    // Touch phase: the marker ring and the Δ text are light, so the landmarks
    // are still the only dark pixels (the camera's blob finder sees nothing new).
    let shot = b.screenshot().await.unwrap();
    if let Some(dir) = std::env::var_os("TABLETCAL_SAVE_SCREENSHOTS") {
        shot.save(std::path::Path::new(&dir).join("tablet-touch-phase.png"))
            .unwrap();
    }
    let expected: BTreeSet<(u32, u32)> = d
        .hub
        .show()
        .layout
        .landmarks
        .iter()
        .flat_map(|l| {
            let (x, y) = (l.x as u32 * 2, l.y as u32 * 2);
            [(x - 1, y - 1), (x, y - 1), (x - 1, y), (x, y)]
        })
        .collect();
    assert_eq!(dark_pixels(&shot), expected);
    let marked = shot
        .enumerate_pixels()
        .filter(|(_, _, p)| p.0 != [0, 0, 0, 255] && p.0 != [255, 255, 255, 255])
        .count();
    assert!(
        marked > 0,
        "the touch phase marks the active landmark and shows the Δ"
    );

    // Every frame the page sent has exactly the shape of a golden example.
    let frames = b.take_events("Network.webSocketFrameSent");
    let sent_kinds: Vec<String> = frames
        .iter()
        .map(|f| {
            let text = f["params"]["response"]["payloadData"].as_str().unwrap();
            let msg: serde_json::Value = serde_json::from_str(text).unwrap();
            let kind = msg["type"].as_str().unwrap().to_owned();
            let golden = match kind.as_str() {
                "hello" => include_str!("../../fixtures/tablet/hello.json"),
                "contact" => include_str!("../../fixtures/tablet/contact.json"),
                "shown" => include_str!("../../fixtures/tablet/shown.json"),
                other => panic!("the page sent an unexpected {other:?}"),
            };
            let golden: serde_json::Value = serde_json::from_str(golden).unwrap();
            assert!(
                same_shape(&msg, &golden),
                "{text}\ndoes not have the shape of\n{golden}"
            );
            kind
        })
        .collect();
    assert_eq!(sent_kinds.first().map(String::as_str), Some("hello"));
    assert_eq!(
        sent_kinds.iter().filter(|k| *k == "contact").count() as u64,
        sent
    );
    b.close().await.unwrap();
}

/// Whether `actual` has the structure of `golden`: the same object keys,
/// recursively; array elements shaped like the golden's first element (an
/// empty array fits any); the same JSON type at the leaves.
fn same_shape(actual: &serde_json::Value, golden: &serde_json::Value) -> bool {
    use serde_json::Value;
    match (actual, golden) {
        (Value::Object(a), Value::Object(g)) => {
            a.len() == g.len()
                && a.iter()
                    .all(|(k, v)| g.get(k).is_some_and(|gv| same_shape(v, gv)))
        }
        (Value::Array(a), Value::Array(g)) => a
            .iter()
            .all(|v| g.first().is_some_and(|gv| same_shape(v, gv))),
        (Value::Number(_), Value::Number(_))
        | (Value::String(_), Value::String(_))
        | (Value::Bool(_), Value::Bool(_))
        | (Value::Null, Value::Null) => true,
        _ => false,
    }
}

#[tokio::test]
async fn the_page_says_why_it_lost_the_daemon_and_reconnects_by_itself() {
    let mut first = TestDaemon::start(Config::default()).await.unwrap();
    let addr = first.addr;
    let mut b = open_page(&first).await;
    first.shutdown.cancel();
    within(LIMIT, "the first daemon to stop", &mut first.task)
        .await
        .unwrap()
        .unwrap();
    b.wait_for(
        "!document.getElementById('status').hidden && \
         document.getElementById('status').textContent.includes('shutting down')",
        LIMIT,
    )
    .await
    .unwrap();

    // A daemon on the same address again: the page comes back without a reload.
    let second = TestDaemon::start_on(addr, Config::default()).await.unwrap();
    second
        .wait_for_tablets(1, LIMIT, "the page to reconnect")
        .await;
    b.wait_for("document.getElementById('status').hidden", LIMIT)
        .await
        .unwrap();
    let mut touches = second.hub.subscribe();
    b.tap(400.0, 150.0, "pen").await.unwrap();
    let touch = within(LIMIT, "a touch after reconnecting", touches.recv())
        .await
        .unwrap();
    assert_eq!((touch.contact.x, touch.contact.y), (400.0, 150.0));
    b.close().await.unwrap();
}
