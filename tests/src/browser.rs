//! Headless Chromium driven over the DevTools protocol (CDP) with
//! tokio-tungstenite: launch with a fresh profile, open a page in a tab, send
//! commands, wait for page state. Every wait has a deadline; nothing sleeps.
//!
//! Chromium is looked up as `$TABLETCAL_CHROMIUM`, else `/usr/bin/chromium`, else
//! `chromium` on PATH. If it is missing the test FAILS with a message saying how
//! to install it (`./run-tests`, the README's test command, installs Debian's `chromium` when it is missing).

use std::collections::VecDeque;
use std::path::PathBuf;
use std::process::Stdio;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use anyhow::{Context, anyhow, bail};
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::net::TcpStream;
use tokio::process::{Child, Command};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

/// How long a single CDP command may take.
const CALL_DEADLINE: Duration = Duration::from_secs(20);
/// How long Chromium may take to start and print its DevTools address.
const START_DEADLINE: Duration = Duration::from_secs(30);

static PROFILE_COUNTER: AtomicU32 = AtomicU32::new(0);

/// The Chromium binary to run.
pub fn chromium_path() -> anyhow::Result<PathBuf> {
    if let Some(p) = std::env::var_os("TABLETCAL_CHROMIUM") {
        return Ok(PathBuf::from(p));
    }
    let debian = PathBuf::from("/usr/bin/chromium");
    if debian.exists() {
        return Ok(debian);
    }
    if let Some(path) = std::env::var_os("PATH") {
        for dir in std::env::split_paths(&path) {
            for name in ["chromium", "chromium-browser", "google-chrome"] {
                let p = dir.join(name);
                if p.exists() {
                    return Ok(p);
                }
            }
        }
    }
    bail!(
        "headless Chromium is required for the browser tests but was not found \
         (looked at $TABLETCAL_CHROMIUM, /usr/bin/chromium, PATH); install it with \
         `apt-get install chromium chromium-driver` (./run-tests does this)"
    )
}

/// A running headless Chromium with one tab attached.
#[derive(Debug)]
pub struct Browser {
    // `None` once closed.
    child: Option<Child>,
    profile: PathBuf,
    ws: WebSocketStream<MaybeTlsStream<TcpStream>>,
    session: String,
    next_id: u64,
    events: VecDeque<Value>,
}

impl Browser {
    /// Launches Chromium headless with a fresh profile and opens a blank tab.
    pub async fn launch() -> anyhow::Result<Self> {
        let exe = chromium_path()?;
        let n = PROFILE_COUNTER.fetch_add(1, Ordering::Relaxed);
        let profile =
            std::env::temp_dir().join(format!("tabletcal-chromium-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&profile)
            .with_context(|| format!("cannot create {}", profile.display()))?;
        let mut child = Command::new(&exe)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--hide-scrollbars",
                "--force-color-profile=srgb",
                "--remote-debugging-port=0",
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg("about:blank")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .kill_on_drop(true)
            .spawn()
            .with_context(|| {
                format!(
                    "cannot start {} (install Debian's chromium: ./run-tests does)",
                    exe.display()
                )
            })?;
        let stderr = child.stderr.take().expect("stderr is piped");
        let mut lines = BufReader::new(stderr).lines();
        let url = tokio::time::timeout(START_DEADLINE, async {
            let mut seen = Vec::new();
            while let Some(line) = lines.next_line().await? {
                if let Some(rest) = line.split("DevTools listening on ").nth(1) {
                    // Keep draining stderr so Chromium never blocks on a full pipe.
                    tokio::spawn(async move { while let Ok(Some(_)) = lines.next_line().await {} });
                    return anyhow::Ok(rest.trim().to_owned());
                }
                seen.push(line);
            }
            Err(anyhow!(
                "Chromium exited before it printed its DevTools address:\n{}",
                seen.join("\n")
            ))
        })
        .await
        .map_err(|_| anyhow!("Chromium did not start within {START_DEADLINE:?}"))??;
        let (ws, _) = tokio_tungstenite::connect_async(&url)
            .await
            .with_context(|| format!("cannot connect to Chromium's DevTools at {url}"))?;
        let mut browser = Self {
            child: Some(child),
            profile,
            ws,
            session: String::new(),
            next_id: 1,
            events: VecDeque::new(),
        };
        let target = browser
            .call_browser("Target.createTarget", json!({ "url": "about:blank" }))
            .await?;
        let target_id = target["targetId"]
            .as_str()
            .ok_or_else(|| anyhow!("no targetId in {target}"))?
            .to_owned();
        let attached = browser
            .call_browser(
                "Target.attachToTarget",
                json!({ "targetId": target_id, "flatten": true }),
            )
            .await?;
        browser.session = attached["sessionId"]
            .as_str()
            .ok_or_else(|| anyhow!("no sessionId in {attached}"))?
            .to_owned();
        Ok(browser)
    }

    /// Takes the DevTools events named `method` received so far, oldest first
    /// (events arrive while commands wait for their replies).
    pub fn take_events(&mut self, method: &str) -> Vec<Value> {
        let (taken, kept) = std::mem::take(&mut self.events)
            .into_iter()
            .partition(|e| e["method"] == method);
        self.events = kept;
        taken.into()
    }

    /// A command to the browser itself.
    async fn call_browser(&mut self, method: &str, params: Value) -> anyhow::Result<Value> {
        self.send(method, params, None, CALL_DEADLINE).await
    }

    /// A command to the attached tab.
    pub async fn call(&mut self, method: &str, params: Value) -> anyhow::Result<Value> {
        let session = self.session.clone();
        self.send(method, params, Some(session), CALL_DEADLINE)
            .await
    }

    /// Sends one command and waits at most `deadline` for its reply.
    async fn send(
        &mut self,
        method: &str,
        params: Value,
        session: Option<String>,
        deadline: Duration,
    ) -> anyhow::Result<Value> {
        let id = self.next_id;
        self.next_id += 1;
        let mut msg = json!({ "id": id, "method": method, "params": params });
        if let Some(s) = session {
            msg["sessionId"] = Value::String(s);
        }
        self.ws.send(Message::Text(msg.to_string().into())).await?;
        let reply = tokio::time::timeout(deadline, async {
            loop {
                let v = self.read().await?;
                if v["id"].as_u64() == Some(id) {
                    return anyhow::Ok(v);
                }
                self.events.push_back(v);
            }
        })
        .await
        .map_err(|_| anyhow!("{method}: no answer within {deadline:?}"))??;
        if let Some(err) = reply.get("error") {
            bail!("{method} failed: {err}");
        }
        Ok(reply["result"].clone())
    }

    async fn read(&mut self) -> anyhow::Result<Value> {
        loop {
            match self.ws.next().await {
                None => bail!("Chromium closed the DevTools connection"),
                Some(Err(e)) => return Err(e.into()),
                Some(Ok(Message::Text(t))) => return Ok(serde_json::from_str(t.as_str())?),
                Some(Ok(_)) => {}
            }
        }
    }

    /// Evaluates `expression` in the page (awaiting it if it is a promise) and
    /// returns its value.
    pub async fn eval(&mut self, expression: &str) -> anyhow::Result<Value> {
        self.eval_within(expression, CALL_DEADLINE).await
    }

    /// [`Browser::eval`] for an expression that may take up to `deadline`.
    async fn eval_within(&mut self, expression: &str, deadline: Duration) -> anyhow::Result<Value> {
        let session = self.session.clone();
        let r = self
            .send(
                "Runtime.evaluate",
                json!({ "expression": expression, "awaitPromise": true, "returnByValue": true }),
                Some(session),
                deadline,
            )
            .await?;
        if let Some(ex) = r.get("exceptionDetails") {
            bail!("page threw: {ex}");
        }
        Ok(r["result"]["value"].clone())
    }

    /// Waits (in the page, frame by frame) until the JavaScript `condition` is
    /// true, for at most `limit`.
    pub async fn wait_for(&mut self, condition: &str, limit: Duration) -> anyhow::Result<()> {
        let ms = limit.as_millis();
        let script = format!(
            "new Promise((resolve) => {{
               const start = performance.now();
               const tick = () => {{
                 let ok = false;
                 try {{ ok = !!({condition}); }} catch (e) {{}}
                 if (ok) return resolve(true);
                 if (performance.now() - start > {ms}) return resolve(false);
                 requestAnimationFrame(tick);
               }};
               tick();
             }})"
        );
        // The page gives up after `limit`; its answer then needs a moment more
        // (a longer `limit` than CALL_DEADLINE must not fail as "no answer").
        if self.eval_within(&script, limit + CALL_DEADLINE).await? != Value::Bool(true) {
            let unmet = self.unmet_parts(condition).await;
            bail!("the page did not reach `{condition}` within {limit:?}; {unmet}");
        }
        Ok(())
    }

    /// Which of `condition`'s top-level `&&` parts are false now, each with
    /// what its left side reads (`a === b`: the page's `a`), for a time-out's
    /// message.
    async fn unmet_parts(&mut self, condition: &str) -> String {
        let mut unmet = Vec::new();
        for part in top_level_conjuncts(condition) {
            let probe = format!(
                "(() => {{ try {{ return !!({part}); }} catch (e) {{ return 'threw ' + e; }} }})()"
            );
            match self.eval(&probe).await {
                Ok(Value::Bool(true)) => {}
                Ok(v) => {
                    let left = part.split("===").next().unwrap_or(part).trim();
                    // A shown/hidden part: what the element says matters more.
                    let left = left.strip_suffix(".hidden").map_or(left.to_string(), |el| {
                        format!("[{el}.hidden, {el}.textContent]")
                    });
                    let left = left.as_str();
                    let reads = match self
                        .eval(&format!("(() => {{ try {{ return JSON.stringify({left}); }} catch (e) {{ return 'threw ' + e; }} }})()"))
                        .await
                    {
                        Ok(Value::String(s)) => s,
                        Ok(other) => other.to_string(),
                        Err(e) => format!("(unreadable: {e})"),
                    };
                    let why = if v == Value::Bool(false) {
                        String::new()
                    } else {
                        format!(" ({v})")
                    };
                    unmet.push(format!("`{part}` is false{why}: `{left}` is {reads}"));
                }
                Err(e) => unmet.push(format!("`{part}` could not be read: {e}")),
            }
        }
        if unmet.is_empty() {
            "every part holds now (it came true after the limit)".to_string()
        } else {
            unmet.join("; ")
        }
    }

    /// A PNG screenshot of the viewport, decoded.
    pub async fn screenshot(&mut self) -> anyhow::Result<image::RgbaImage> {
        use base64::Engine;
        let r = self
            .call("Page.captureScreenshot", json!({ "format": "png" }))
            .await?;
        let data = r["data"]
            .as_str()
            .ok_or_else(|| anyhow!("no screenshot data"))?;
        let png = base64::engine::general_purpose::STANDARD.decode(data)?;
        Ok(image::load_from_memory_with_format(&png, image::ImageFormat::Png)?.to_rgba8())
    }

    /// A pointer press and release at (`x`, `y`) CSS px with `pointer_type`
    /// ("pen" or "mouse").
    pub async fn tap(&mut self, x: f64, y: f64, pointer_type: &str) -> anyhow::Result<()> {
        for kind in ["mousePressed", "mouseReleased"] {
            self.call(
                "Input.dispatchMouseEvent",
                json!({
                    "type": kind, "x": x, "y": y, "button": "left", "buttons": 1,
                    "clickCount": 1, "pointerType": pointer_type, "force": 0.5
                }),
            )
            .await?;
        }
        Ok(())
    }
}

impl Browser {
    /// Asks Chromium to quit (so it ends its helper processes itself), waits
    /// for it to exit and removes its profile.
    pub async fn close(mut self) -> anyhow::Result<()> {
        // The reply may never come: Chromium closes the connection as it quits.
        let _ = tokio::time::timeout(
            Duration::from_secs(5),
            self.call_browser("Browser.close", json!({})),
        )
        .await;
        if let Some(mut child) = self.child.take() {
            if tokio::time::timeout(CALL_DEADLINE, child.wait())
                .await
                .is_err()
            {
                child.start_kill()?;
                child.wait().await?;
            }
        }
        // Chromium's helper processes may still be finishing their last writes
        // into the profile after the main process exits: a few bounded tries.
        // This is clean-up, not a wait for the test's result.
        let mut last = None;
        for _ in 0..20 {
            match std::fs::remove_dir_all(&self.profile) {
                Ok(()) => return Ok(()),
                Err(err) if err.kind() == std::io::ErrorKind::NotFound => return Ok(()),
                Err(err) => last = Some(err),
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        if let Some(err) = last {
            eprintln!("note: cannot remove {}: {err}", self.profile.display());
        }
        Ok(())
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        // A test that failed before `close`: end Chromium (kill_on_drop would
        // too) and remove what of the profile it is no longer writing.
        if let Some(child) = &mut self.child {
            let _ = child.start_kill();
            let _ = std::fs::remove_dir_all(&self.profile);
        }
    }
}

/// `condition` split at its top-level `&&` (outside brackets and strings).
fn top_level_conjuncts(condition: &str) -> Vec<&str> {
    let bytes = condition.as_bytes();
    let (mut depth, mut quote, mut start) = (0i32, None::<u8>, 0);
    let mut parts = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let c = bytes[i];
        match quote {
            Some(_) if c == b'\\' => i += 1,
            Some(q) if c == q => quote = None,
            Some(_) => {}
            None => match c {
                b'\'' | b'"' | b'`' => quote = Some(c),
                b'(' | b'[' | b'{' => depth += 1,
                b')' | b']' | b'}' => depth -= 1,
                b'&' if depth == 0 && bytes.get(i + 1) == Some(&b'&') => {
                    parts.push(condition[start..i].trim());
                    i += 1;
                    start = i + 1;
                }
                _ => {}
            },
        }
        i += 1;
    }
    parts.push(condition[start..].trim());
    parts
}

#[cfg(test)]
mod tests {
    use super::top_level_conjuncts;

    #[test]
    fn a_condition_splits_at_its_top_level_ands_only() {
        assert_eq!(
            top_level_conjuncts("a === 1 && (b && c) && f('&&') && d.e"),
            ["a === 1", "(b && c)", "f('&&')", "d.e"]
        );
        assert_eq!(top_level_conjuncts("x"), ["x"]);
    }
}
