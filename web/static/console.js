// The experimenter's console: sign-in, studies, a study's page, the session runner.
// The operator's place lives in the address (#/session/3), so a reload or a server restart
// brings them back where they were; live updates come over one Server-Sent-Event stream.
"use strict";
(() => {
  const app = document.getElementById("app");
  const banner = document.getElementById("banner");
  const conn = document.getElementById("connection");
  const state = { me: null, hello: null, stream: null, view: null, telemetry: null, latch: null };
  const latchBar = document.getElementById("latch");

  // -- the E-STOP latch: shown on every page of every open console until an operator resets it --
  async function refreshLatch() {
    if (!state.me) { latchBar.classList.add("hidden"); return; }
    let control;
    try { control = await api("GET", "/api/control"); } catch (err) { return; }
    applyControl(control);
  }
  function applyControl(control) {
    // The E-STOP's own listener: its port, on the host this console was opened with (the
    // server may listen on 0.0.0.0, which a browser must not be sent to).
    let port = null;
    try { port = control.estop_url ? new URL(control.estop_url).port : null; } catch (err) { port = null; }
    state.estopUrl = port ? `http://${location.hostname}:${port}/estop` : null;
    applyLatch(control.estop);
  }
  function applyLatch(estop) {
    const latch = estop || { latched: false };
    const was = !!(state.latch && state.latch.latched);
    state.latch = latch;
    latchBar.classList.toggle("hidden", !latch.latched);
    if (latch.latched) {
      const at = latch.at ? new Date(/Z|[+-]\d\d:\d\d$/.test(latch.at) ? latch.at : `${latch.at}Z`).toLocaleTimeString() : "";
      document.getElementById("latch-text").textContent = `${at} by ${latch.by}: ${latch.reason || "no reason given"}.`;
    }
    if (was !== !!latch.latched && state.view && state.view.refresh && !state.view.readsControl) state.view.refresh();
  }
  document.getElementById("latch-reset").addEventListener("click", async () => {
    const reason = window.prompt("Why is it safe to run trials again? (recorded in the audit log)");
    if (reason === null) return;
    try {
      await api("POST", "/api/control/estop/reset", { reason });
      show("E-STOP reset: trials can start again.", "warn");
    } catch (err) {
      show(`E-STOP not reset: ${err.message}`, "bad");
    }
    refreshLatch();
  });

  // -- E-STOP: always visible, needs no sign-in ---------------------------------------------
  // It presses the E-STOP's own listener first (a process of its own with its own line to the
  // control process: nothing the server is busy with slows it), as a simple request
  // (text/plain: no preflight), then the application's route.
  async function pressEstop(reason) {
    if (state.estopUrl) {
      try {
        const r = await fetch(state.estopUrl, { method: "POST", body: JSON.stringify({ reason }), headers: { "Content-Type": "text/plain" }, cache: "no-store" });
        if (r.ok || r.status === 429) return await r.json();
      } catch (err) { /* the listener unreachable: the application's route below */ }
    }
    return api("POST", "/api/control/estop", { reason });
  }
  document.getElementById("estop").addEventListener("click", async () => {
    try {
      // The press is audited by its caller's address (it needs no sign-in); who was signed in at
      // this console goes with its reason.
      const who = state.me ? ` (signed in: ${state.me.username})` : "";
      const r = await pressEstop(`operator pressed E-STOP in the console${who}`);
      const told = r.via === "control process" && typeof r.stop_ms === "number" ? ` (told in ${r.stop_ms.toFixed(0)} ms)` : "";
      show(r.sent ? `E-STOP sent: the robot is stopping${told}.` : `E-STOP could not reach the control process: ${r.error}`, r.sent ? "warn" : "bad");
    } catch (err) {
      show(`E-STOP failed: ${err.message}. Use the hardware stop.`, "bad");
    }
    if (state.view && state.view.refresh) state.view.refresh();
    refreshLatch();
  });
  document.getElementById("signout").addEventListener("click", async () => {
    try { await api("POST", "/api/auth/logout"); } catch (err) { /* signed out already */ }
    state.me = null;
    if (state.stream) { state.stream.close(); state.stream = null; }
    showOperator();
    location.hash = "#/login";
  });

  function show(text, kind = "warn") {
    banner.textContent = text;
    banner.className = `banner ${kind}`;
    banner.id = "banner";
  }
  function hideBanner() { banner.className = "banner hidden"; }
  function setConnection(s) {
    conn.className = s;
    conn.textContent = s === "live" ? "live" : "reconnecting…";
  }

  // -- auth ---------------------------------------------------------------------------------
  async function whoami() {
    try {
      state.me = await api("GET", "/api/auth/me");
    } catch (err) {
      state.me = null;
    }
    showOperator();
    return state.me;
  }

  // The header's operator, Sign out and live indicator follow who is signed in (after signing out
  // no stream is open: nothing is live).
  function showOperator() {
    document.getElementById("who").textContent = state.me ? state.me.username : "";
    document.getElementById("signout").classList.toggle("hidden", !state.me);
    if (!state.me && !state.stream) {
      conn.className = "down";
      conn.textContent = "signed out";
    }
  }

  function toLogin() {
    const here = location.hash && !location.hash.startsWith("#/login") ? location.hash : "#/";
    location.hash = `#/login?next=${encodeURIComponent(here)}`;
  }

  // Every API call of the console: a 401 sends the operator to sign in, and back afterwards.
  async function call(method, path, body) {
    try {
      return await api(method, path, body);
    } catch (err) {
      if (err.status === 401) { toLogin(); }
      throw err;
    }
  }

  function openStream() {
    if (state.stream) return;
    state.stream = liveStream(
      "/api/live",
      {
        hello: (d) => { state.hello = d; if (state.view && state.view.onHello) state.view.onHello(d); if (state.view && state.view.refresh) state.view.refresh(); },
        telemetry: (d) => { state.telemetry = d; if (state.view && state.view.onTelemetry) state.view.onTelemetry(d); },
        changed: debounce(() => {
          // The session view reads the control status (and so the latch) itself.
          if (!(state.view && state.view.readsControl)) refreshLatch();
          if (state.view && state.view.refresh) state.view.refresh();
        }, 120),
        safety: (d) => show(`Safety: ${d.rule}: ${d.detail} (${d.action})`, "bad"),
      },
      setConnection,
    );
  }

  function loginView(params) {
    const next = params.get("next") || "#/";
    const error = h("p", { class: "error", role: "alert", id: "login-error" });
    const user = h("input", { name: "username", id: "username", autocomplete: "username", required: true, value: "admin" });
    const pass = h("input", { name: "password", id: "password", type: "password", autocomplete: "current-password", required: true });
    const form = h("form", { class: "card login", id: "login" }, h("h2", {}, "Sign in"), h("label", {}, "Username", user), h("label", {}, "Password", pass), error, h("button", { class: "primary", type: "submit" }, "Sign in"));
    form.addEventListener("submit", async (ev) => {
      ev.preventDefault();
      try {
        await api("POST", "/api/auth/login", { username: user.value, password: pass.value });
        await whoami();
        openStream();
        location.hash = next.startsWith("#/") && !next.startsWith("#/login") ? next : "#/";
      } catch (err) {
        error.textContent = err.status === 401 ? "Wrong username or password." : err.message;
      }
    });
    app.replaceChildren(form);
    pass.focus();
    return {};
  }

  // -- studies ------------------------------------------------------------------------------
  function studiesView() {
    const list = h("div", { id: "studies" });
    app.replaceChildren(h("h1", {}, "Studies"), list);
    const refresh = serialized(load);
    async function load() {
      const studies = await call("GET", "/api/studies");
      list.replaceChildren(...studies.map((st) => h("div", { class: "card" }, h("h2", {}, h("a", { href: `#/study/${st.key}` }, st.name)), h("p", { class: "muted" }, `${st.kind.toUpperCase()} study · key ${st.key} · ${st.enrolled} enrolled · seed ${st.seed}`))));
    }
    refresh().catch(() => {});
    return { refresh: () => refresh().catch(() => {}) };
  }

  function progressOf(session) {
    const total = session.trials.length;
    const done = session.trials.filter((t) => t.status === "completed").length;
    return { total, done };
  }

  function studyView(key) {
    const head = h("div", {});
    const people = h("tbody", {});
    const balance = h("div", {});
    const results = h("div", {});
    const enrol = h("button", { class: "primary", id: "enrol", type: "button" }, "Enrol a participant");
    const personal = h("input", { type: "checkbox", id: "personal" });
    const exports = h("div", { class: "inline", id: "exports" });
    const tables = ["participants", "trials", "metrics", "surveys", "audit"];
    function exportLinks() {
      exports.replaceChildren(...tables.map((t) => h("a", { class: "button", href: `/api/studies/${key}/export/${t}?format=csv${personal.checked ? "&personal=true" : ""}`, download: `${key}_${t}.csv`, dataset: { table: t } }, `${t}.csv`)));
    }
    personal.addEventListener("change", exportLinks);
    exportLinks();
    enrol.addEventListener("click", async () => {
      enrol.disabled = true;
      try {
        const p = await call("POST", `/api/studies/${key}/participants`);
        location.hash = `#/session/${p.session_id}`;
      } catch (err) { show(`Enrolment failed: ${err.message}`, "bad"); }
      enrol.disabled = false;
    });
    const chart = h("canvas", { class: "plot", id: "results-plot" });
    const reportFrame = h("iframe", { class: "report hidden", id: "report-frame", title: "Analysis report" });
    const reportLink = h("a", { class: "hidden", id: "report-link", target: "_blank", href: `/api/studies/${key}/report/index.html` }, "open the report in a new tab");
    const reportButton = h("button", { type: "button", id: "build-report" }, "Build the analysis report");
    const showReport = () => { reportFrame.src = `/api/studies/${key}/report/index.html?t=${Date.now()}`; reportFrame.classList.remove("hidden"); reportLink.classList.remove("hidden"); };
    reportButton.addEventListener("click", async () => {
      reportButton.disabled = true;
      reportButton.textContent = "Building…";
      try { await call("POST", `/api/studies/${key}/report`); showReport(); } catch (err) { show(`Report not built: ${err.message}`, "bad"); }
      reportButton.disabled = false;
      reportButton.textContent = "Rebuild the analysis report";
    });
    fetch(`/api/studies/${key}/report/index.html`, { method: "GET", credentials: "same-origin" }).then((r) => { if (r.ok) { showReport(); reportButton.textContent = "Rebuild the analysis report"; } }).catch(() => {});
    app.replaceChildren(
      head,
      h("div", { class: "grid2" },
        h("div", { class: "card" }, h("h2", {}, "Participants"), h("p", {}, enrol), h("table", { id: "participants" }, h("thead", {}, h("tr", {}, h("th", {}, "Code"), h("th", {}, "#"), h("th", {}, "State"), h("th", {}, "Progress"), h("th", {}, ""))), people)),
        h("div", {},
          h("div", { class: "card" }, h("h2", {}, "Counterbalancing"), balance),
          h("div", { class: "card" }, h("h2", {}, "Export"), exports, h("label", {}, personal, " include personal data (demographics, consent; audited)")))),
      h("div", { class: "card" }, h("h2", {}, "Analysis report"), h("p", { class: "muted" }, "The paper's metrics and statistics for the analysed trials: tables, t-tests, correlations, surveys and plots; every number traceable to its trials."), h("p", {}, reportButton, " ", reportLink), reportFrame),
      h("div", { class: "card" }, h("h2", {}, "Results"), h("p", { class: "muted" }, "Analysed trials only (the last trials of each task type per controller), completed attempts. Mean ± std over trials."), h("h3", {}, "Completion time (s) per controller and task"), chart, results),
    );

    const refresh = serialized(load);
    async function load() {
      const [study, list, bal, res] = await Promise.all([call("GET", `/api/studies/${key}`), call("GET", `/api/studies/${key}/participants`), call("GET", `/api/studies/${key}/balance`), call("GET", `/api/studies/${key}/results`)]);
      head.replaceChildren(h("p", {}, h("a", { href: "#/" }, "Studies"), " / ", study.key), h("h1", {}, study.name), h("p", { class: "muted" }, `${study.kind.toUpperCase()} · ${study.enrolled} enrolled · seed ${study.seed}`));
      const sessions = await Promise.all(list.map((p) => call("GET", `/api/sessions/${p.session_id}`)));
      if (!list.length) people.replaceChildren(h("tr", {}, h("td", { colspan: 5, class: "muted", id: "no-participants" }, "No participants yet. Enrol a participant to open their session: the schedule, counterbalancing and results appear as sessions run.")));
      else people.replaceChildren(...list.map((p, i) => {
        const { total, done } = progressOf(sessions[i]);
        const bar = h("div", {});
        bar.style.width = `${total ? (100 * done) / total : 0}%`;
        return h("tr", { dataset: { code: p.code } }, h("td", {}, p.code), h("td", {}, String(p.enrolment_index)), h("td", {}, h("span", { class: "pill" }, p.state)), h("td", {}, h("div", { class: "bar", title: `${done}/${total}` }, bar), h("span", { class: "muted" }, `${done}/${total} trials`)), h("td", {}, h("a", { href: `#/session/${p.session_id}` }, "open session")));
      }));
      balance.replaceChildren(
        h("table", { id: "balance" }, h("thead", {}, h("tr", {}, h("th", {}, study.kind === "hri" ? "Controller order / task order" : "Cell"), h("th", {}, "Sessions"))), h("tbody", {}, Object.entries(bal.cells).map(([cell, n]) => h("tr", {}, h("td", {}, cell), h("td", {}, String(n)))))),
        h("p", { class: bal.spread > 1 ? "error" : "muted" }, `Spread between the fullest and emptiest cell: ${bal.spread}`),
      );
      const LABELS = { completion_time_s: "Completion time (s)", mje: "MJ error", mtm: "MTM (torque change)", avg_lateral_velocity: "Lateral speed (m/s)", avg_angular_velocity: "Angular speed (rad/s)", final_position_error_m: "Final position error (m)" };
      const cell = (x) => (x.n ? (x.n > 1 ? `${fmt(x.mean, 3)} ± ${fmt(x.std, 3)}` : fmt(x.mean, 3)) : "–");
      const row = (r, withCode) => h("tr", {}, withCode ? h("td", {}, r.participant) : null, h("td", {}, `${r.label} (${r.controller})`), h("td", {}, r.task), h("td", {}, String(r.trials)), ...res.metrics.map((m) => h("td", {}, cell(r[m]))));
      const headRow = (withCode) => h("thead", {}, h("tr", {}, withCode ? h("th", {}, "Participant") : null, h("th", {}, "Controller"), h("th", {}, "Task"), h("th", {}, "n"), ...res.metrics.map((m) => h("th", {}, LABELS[m] || m))));
      const OUTCOME_KEYS = [["attempts", "attempts"], ["completed", "completed"], ["timed_out", "timed out"], ["aborted", "aborted"], ["invalid", "invalid"], ["excluded", "trials excluded"], ["never_completed", "never completed"]];
      const outcomeRows = Object.entries(res.outcomes || {}).flatMap(([condition, byTask]) => Object.entries(byTask).filter(([, c]) => c.attempts || c.excluded).map(([task, c]) => h("tr", { dataset: { condition, task } }, h("td", {}, condition), h("td", {}, task), ...OUTCOME_KEYS.map(([k]) => h("td", { dataset: { key: k } }, String(c[k] ?? 0))))));
      results.replaceChildren(
        h("h3", {}, "What became of every attempt"),
        h("p", { class: "muted" }, "Every attempt counts here, whatever its outcome; a trial excluded (by an operator, or after the study's attempt limit) is left out of the means below."),
        outcomeRows.length ? h("table", { class: "outcomes", id: "outcomes" }, h("thead", {}, h("tr", {}, h("th", {}, "Condition"), h("th", {}, "Task"), ...OUTCOME_KEYS.map(([, label]) => h("th", {}, label)))), h("tbody", {}, outcomeRows)) : h("p", { class: "muted" }, "No attempts yet."),
        h("h3", {}, "Study"), h("table", { id: "results-study" }, headRow(false), h("tbody", {}, res.study.map((r) => row(r, false)))), h("h3", {}, "Per participant"), h("table", { id: "results-participants" }, headRow(true), h("tbody", {}, res.per_participant.map((r) => row(r, true)))));
      const colours = { A: "#1f5fa8", B: "#f08c28" };
      barChart(chart, res.study.map((r) => ({ name: `${r.label} ${r.task}`, mean: r.completion_time_s.mean, std: r.completion_time_s.std, n: r.completion_time_s.n, color: colours[r.label] })));
    }
    refresh().catch((err) => show(err.message, "bad"));
    return { refresh: () => refresh().catch(() => {}) };
  }

  // -- the session runner -------------------------------------------------------------------
  function sessionView(id) {
    const head = h("div", { id: "session-head" });
    const steps = h("div", { class: "steps", id: "steps" });
    const action = h("div", { class: "card", id: "action" });
    const scheduleBody = h("tbody", {});
    const practiceList = h("div", { id: "practice" });
    const tabletCard = h("div", { class: "card", id: "tablet" });
    const notesList = h("ul", {});
    const noteText = h("textarea", { id: "note", placeholder: "What happened (kept with who and when, and the trial running)" });
    const noteButton = h("button", { type: "button", id: "add-note" }, "Add note");
    const modeEl = h("span", { class: "mode", id: "mode" }, "–");
    const timerEl = h("span", { class: "timer", id: "timer" }, "0.0 s");
    const controlEl = h("span", { class: "muted", id: "control" }, "");
    const realEl = h("span", { class: "muted", id: "real-time" }, "");
    // The controllers' real names stay hidden behind the blinded labels (A, B) unless the
    // operator shows them: a participant may see this screen. Remembered in this browser.
    const namesToggle = h("input", { type: "checkbox", id: "show-controllers" });
    namesToggle.checked = localStorage.getItem("comanip.showControllers") === "1";
    namesToggle.addEventListener("change", () => {
      localStorage.setItem("comanip.showControllers", namesToggle.checked ? "1" : "0");
      if (data) { renderSchedule(); renderControl(); }
    });
    let lastControl = null;
    const trialCard = h("div", { class: "card hidden", id: "trial-card" });
    const viserFrame = h("iframe", { class: "viser", id: "viser", title: "Live 3D view of the lab" });
    const viserNote = h("p", { class: "muted" }, "The 3D view appears when the control process serves it.");
    const fullScreen = h("button", { type: "button", class: "small", id: "viser-fullscreen", title: "Show the 3D view on the whole screen (Esc to leave)" }, "Full screen");
    fullScreen.addEventListener("click", () => { if (viserFrame.requestFullscreen) viserFrame.requestFullscreen().catch(() => {}); });
    // The 3D view costs what a browser pays to render it: on a PC without a GPU (a software
    // WebGL renderer) it made every click of the console slow, so there it starts hidden, and a
    // light 2D top view, drawn from the telemetry at most 10 times a second, takes its place.
    // One click shows it; the choice is remembered in this browser. Hidden, the 3D view is not
    // loaded at all (nothing renders).
    const liveTop = h("canvas", { class: "topview live hidden", id: "live-top", dataset: { points: "0" } });
    const viewToggle = h("button", { type: "button", class: "small", id: "viser-toggle" }, "");
    const software = softwareRenderer();
    const chosen = localStorage.getItem("comanip.view3d");
    let view3d = chosen ? chosen === "on" : !software;
    viewToggle.addEventListener("click", () => { view3d = !view3d; localStorage.setItem("comanip.view3d", view3d ? "on" : "off"); applyView(); });
    const live = { x_m: [], y_m: [], yaw_rad: [] };
    let liveDrawn = 0;
    const tauCanvas = h("canvas", { class: "plot", id: "plot-torque" });
    const twistCanvas = h("canvas", { class: "plot", id: "plot-twist" });
    const th = (state.hello && state.hello.thresholds) || { tau_z_nm: 3, tau_x_nm: 1.5 };
    const tauChart = new StripChart(tauCanvas, { series: [{ color: "#b42318" }, { color: "#1f5fa8" }], unit: "N·m", thresholds: [{ value: th.tau_z_nm, color: "#b42318" }, { value: th.tau_x_nm, color: "#1f5fa8" }] });
    const twistChart = new StripChart(twistCanvas, { series: [{ color: "#1a7f37" }, { color: "#f08c28" }, { color: "#8c50b4" }], unit: "m/s, rad/s" });
    let data = null, lastSignature = null, link = null, telemetryTrial = null, viserPort = null;
    let chosenAttempt = null, shownAttempt = null, cardSignature = null, replay = null;

    noteButton.addEventListener("click", async () => {
      if (!noteText.value.trim()) return;
      try { await call("POST", `/api/sessions/${id}/notes`, { text: noteText.value }); noteText.value = ""; } catch (err) { show(`Note not saved: ${err.message}`, "bad"); }
    });

    app.replaceChildren(
      head,
      steps,
      h("div", { class: "runner" },
        h("div", {},
          action,
          trialCard,
          h("div", { class: "card" }, h("h2", {}, "Schedule"), h("p", { class: "muted small" }, h("label", {}, namesToggle, " Show controller names (hidden: a participant may see this screen)")), h("div", { class: "scroll" }, h("table", { class: "schedule", id: "schedule" }, h("thead", {}, h("tr", {}, ["#", "Block", "Label", "Task", "Direction", "Rep", "Status", "Attempts", ""].map((x) => h("th", {}, x)))), scheduleBody)), practiceList),
          tabletCard,
          h("div", { class: "card notes" }, h("h2", {}, "Notes"), noteText, h("p", {}, noteButton), notesList)),
        h("div", {},
          h("div", { class: "card" }, h("div", { class: "now" }, h("span", {}, "Mode ", modeEl), h("span", {}, "Trial time ", timerEl), realEl, controlEl), liveTop, viserFrame, h("p", { class: "inline muted" }, viserNote, " ", viewToggle, " ", fullScreen)),
          h("div", { class: "card" },
            h("h3", {}, "Partner torques at the board centre"), tauCanvas,
            h("div", { class: "legend" }, h("i", { class: "l-tz" }), "τz", h("i", { class: "l-tx" }), "τx", " · dashed: EVIC's thresholds ±", String(th.tau_z_nm), " and ±", String(th.tau_x_nm), " N·m"),
            h("h3", {}, "Board twist"), twistCanvas,
            h("div", { class: "legend" }, h("i", { class: "l-vx" }), "vx", h("i", { class: "l-vy" }), "vy", h("i", { class: "l-wz" }), "ωz")))),
    );
    for (const [cls, colour] of [["l-tz", "#b42318"], ["l-tx", "#1f5fa8"], ["l-vx", "#1a7f37"], ["l-vy", "#f08c28"], ["l-wz", "#8c50b4"]]) for (const el of app.querySelectorAll(`i.${cls}`)) el.style.background = colour;
    applyView();

    function setViser(port) {
      // A restarted control process serves on a new port: the view follows it (read with the
      // control status on every refresh, and every few seconds: see `watchControl` below).
      if (!port || port === viserPort) return;
      viserPort = port;
      viserNote.textContent = `viser on port ${port}`;
      applyView();
    }

    function applyView() {
      const url = viserPort ? `${location.protocol}//${location.hostname}:${viserPort}/` : null;
      if (view3d) {
        if (url && viserFrame.getAttribute("src") !== url) viserFrame.src = url;
        viserFrame.classList.remove("hidden");
        liveTop.classList.add("hidden");
        fullScreen.classList.remove("hidden");
        viewToggle.textContent = "Hide the 3D view (2D top view)";
      } else {
        viserFrame.removeAttribute("src");  // not loaded: nothing renders
        viserFrame.classList.add("hidden");
        liveTop.classList.remove("hidden");
        fullScreen.classList.add("hidden");
        viewToggle.textContent = software && !localStorage.getItem("comanip.view3d") ? "Show the 3D view (this browser renders it in software: slow)" : "Show the 3D view";
        drawLive(true);
      }
    }

    function drawLive(now = false) {
      if (view3d || !live.x_m.length) return;
      if (!now && performance.now() - liveDrawn < 100) return;
      liveDrawn = performance.now();
      topView(liveTop, live, live.x_m.length - 1);
      liveTop.dataset.points = String(live.x_m.length);
    }

    async function act(method, path, body, what) {
      try {
        const out = await call(method, path, body);
        hideBanner();  // what went wrong before no longer applies
        return out;
      } catch (err) {
        show(`${what}: ${err.message}`, "bad");
        return null;
      } finally {
        refresh();
      }
    }

    function trialLine(t) {
      return `#${t.index} · ${t.task} ${t.direction} · repetition ${t.repetition}`;
    }

    function startStop(startLabel, startBody, nothingToStart = false) {
      const running = data.running;
      const latched = !!(state.latch && state.latch.latched);
      const start = h("button", { class: "start", id: "start-trial", type: "button", disabled: !!running || nothingToStart || latched, title: latched ? "E-STOP is latched: reset it first" : "" }, startLabel);
      const stop = h("button", { class: "stop", id: "stop-trial", type: "button", disabled: !running }, "Stop trial");
      start.addEventListener("click", async () => {
        start.disabled = true;
        hideBanner();
        tauChart.clear(); twistChart.clear();
        await act("POST", `/api/sessions/${id}/trials`, startBody(), "The trial did not start");
      });
      stop.addEventListener("click", async () => { stop.disabled = true; await act("POST", `/api/trials/${running.id}/stop`, { reason: "operator pressed Stop" }, "Stop failed"); });
      // On hardware the participant, not a simulation, knows when the task is done: the
      // experimenter ends the trial as completed when the board is at the goal.
      const hardware = state.hello && state.hello.control && state.hello.control.backend === "hardware";
      const done = hardware ? h("button", { class: "primary", id: "complete-trial", type: "button", disabled: !running }, "Trial done (at the goal)") : null;
      if (done) done.addEventListener("click", async () => { done.disabled = true; await act("POST", `/api/trials/${running.id}/complete`, { reason: "the operator saw the board at the goal" }, "Not completed"); });
      return h("div", { class: "bigbuttons" }, start, done, stop);
    }

    // The paper's sums, with their units: MJE adds |x_mj - x| over the 200 Hz samples (metres, or
    // radians for a turn: server/analysis/metrics.py); MTM adds tau_z'^2 over them.
    const MTM_UNIT = "(N·m/s)² × samples";
    function mjeUnit(a) {
      const task = (a.spec || {}).task;
      return task === "rotation" ? "rad × samples" : task === "translation" || task === "anterior" ? "m × samples" : "× samples";
    }

    function advanceButton(label, held = false) {
      const b = h("button", { class: "primary", id: "advance", type: "button", disabled: !data.can_advance || held }, label || `Continue to ${data.next}`);
      b.addEventListener("click", async () => { b.disabled = true; await act("POST", `/api/sessions/${id}/transition`, { to: data.next }, "Cannot continue"); });
      return b;
    }

    function consentForm() {
      const version = h("input", { id: "consent-version", value: "2024-01", required: true });
      const signed = h("input", { type: "checkbox", id: "consent-signed" });
      const f = h("form", { id: "consent-form" }, h("h2", {}, "Consent"), h("p", {}, "Record the participant's written informed consent."), h("label", {}, h("span", {}, "Form version"), version), h("label", {}, signed, " The participant signed the consent form"), h("button", { class: "primary", type: "submit" }, "Record consent"));
      f.addEventListener("submit", async (ev) => {
        ev.preventDefault();
        if (!signed.checked) { show("Tick that the participant signed the form.", "warn"); return; }
        await act("POST", `/api/participants/${data.participant_id}/consent`, { version: version.value }, "Consent not recorded");
      });
      return f;
    }

    function demographicsForm() {
      const age = h("input", { id: "age", type: "number", min: 18, max: 120, required: true });
      const gender = h("input", { id: "gender", required: true });
      const hand = h("select", { id: "handedness" }, ["right", "left", "ambidextrous"].map((x) => h("option", { value: x }, x)));
      const field = h("input", { id: "field", required: true });
      const fam = h("select", { id: "familiarity" }, [1, 2, 3, 4, 5].map((x) => h("option", { value: x }, String(x))));
      const f = h("form", { id: "demographics-form" }, h("h2", {}, "Demographics"), h("p", { class: "muted" }, "Stored apart from the pseudonymous data; exported only when personal data is asked for."),
        h("label", {}, h("span", {}, "Age (years)"), age), h("label", {}, h("span", {}, "Gender"), gender), h("label", {}, h("span", {}, "Handedness"), hand), h("label", {}, h("span", {}, "Field of study"), field), h("label", {}, h("span", {}, "Familiarity with robots (1-5)"), fam),
        h("button", { class: "primary", type: "submit" }, "Save demographics"));
      f.addEventListener("submit", async (ev) => {
        ev.preventDefault();
        await act("POST", `/api/participants/${data.participant_id}/demographics`, { age: Number(age.value), gender: gender.value, handedness: hand.value, field_of_study: field.value, robot_familiarity: Number(fam.value) }, "Demographics not saved");
      });
      return f;
    }

    // The operating instructions the study gives for a partner (what to tell the participant).
    function operatingInstructions(label) {
      const given = (data.instructions || {})[label];
      if (!given) return h("p", { class: "muted", id: "operating" }, `The study gives no operating instructions for partner ${label}.`);
      return h("div", { class: "operating", id: "operating" }, h("h3", {}, `Tell the participant how to work with partner ${label}`),
        h("p", {}, h("strong", {}, "Moving: "), given.translate), h("p", {}, h("strong", {}, "Turning: "), given.rotate));
    }

    function competencyPanel() {
      const n = Number(data.state.slice(-1));
      const label = data.schedule.competency_order[n - 1];
      const task = h("select", { id: "practice-task" }, ["translation", "rotation", "competency"].map((x) => h("option", { value: x }, x === "competency" ? "competency task (align with the tape)" : x)));
      const dirs = { competency: ["left", "right"], translation: ["left", "right"], rotation: ["cw", "ccw"] };
      const dir = h("select", { id: "practice-direction" });
      const fill = () => dir.replaceChildren(...dirs[task.value].map((x) => h("option", { value: x }, x)));
      task.addEventListener("change", fill);
      fill();
      const done = data.practice.filter((a) => a.schedule_index === -n);
      // Competent only after practice: at least one practice trial with this partner has ended.
      const practised = done.some((a) => a.state !== "running");
      return h("div", {},
        h("h2", {}, `Competency training ${n} of 2: partner ${label}`),
        h("p", {}, "Practice until the participant can align the board with the tape from a translated and rotated position."),
        operatingInstructions(label),
        h("p", { class: "inline" }, "Practice task ", task, " ", dir),
        startStop("Start practice", () => ({ task: task.value, direction: dir.value })),
        h("p", { class: "muted", id: "practice-summary" }, `${done.length} practice trial(s) with partner ${label}: ${done.map((a) => a.state).join(", ") || "none yet"}`),
        h("p", {}, advanceButton(n === 1 ? "Competent: train the other controller" : "Competent: start block 1", !practised),
          practised ? "" : h("span", { class: "muted", id: "advance-why" }, ` (after a practice trial with partner ${label})`)));
    }

    function blockPanel() {
      const remaining = data.trials.filter((t) => t.block === data.block && t.status !== "completed" && t.status !== "excluded");
      const next = remaining.find((t) => t.status !== "running");
      const running = data.running;
      const runningTrial = running ? data.trials.find((t) => t.index === running.schedule_index) : null;
      return h("div", {},
        h("h2", {}, `Block ${data.block}: partner ${data.label}`),
        h("div", { class: "now" },
          h("div", {}, h("div", { class: "muted" }, running ? "Running" : "Next"), h("div", { class: "big", id: "next-trial" }, running ? (runningTrial ? trialLine(runningTrial) : running.trial_key) : next ? trialLine(next) : "block complete")),
          h("div", {}, h("div", { class: "muted" }, "Left in this block"), h("div", { class: "big", id: "remaining" }, String(remaining.length)))),
        startStop("Start trial", () => ({}), !next),
        data.can_advance ? h("p", {}, advanceButton(`Block done: continue to ${data.next}`)) : null);
    }

    function surveyPanel() {
      return h("div", {}, h("h2", {}, `Survey ${data.state.slice(-1)}`), h("p", {}, `Hand the tablet to the participant: the survey about partner ${data.label || ""} is open on their link (see "Participant's tablet").`), h("p", { class: "muted", id: "waiting" }, data.waiting_for ? `Waiting for: ${data.waiting_for}` : "Received."), data.can_advance ? advanceButton() : null);
    }

    function actionPanel() {
      const st = data.state;
      if (st === "consent") return consentForm();
      if (st === "demographics") return demographicsForm();
      if (st.startsWith("competency_")) return competencyPanel();
      if (st.startsWith("block_")) return blockPanel();
      if (st.startsWith("survey_")) return surveyPanel();
      if (st === "complete") return h("div", {}, h("h2", {}, "Session complete"), h("p", {}, h("a", { href: `#/study/${data.study}` }, "Back to the study and its results")));
      if (st === "debrief") {
        return h("div", { id: "debrief" }, h("h2", {}, "Debrief"),
          h("p", {}, "Tell the participant what the study was about: the two partners A and B were two robot controllers, and which was which (the schedule shows it). Answer their questions; note anything they say about the session below."),
          h("p", { class: "muted" }, "Their link stops opening when the session is complete."),
          advanceButton("Debriefed: complete the session"));
      }
      return h("div", {}, h("h2", {}, st), data.waiting_for ? h("p", { class: "muted" }, `Waiting for: ${data.waiting_for}`) : null, data.next ? advanceButton() : null);
    }

    function attemptsCell(t) {
      return t.attempts.map((a) => {
        const pill = h("button", { type: "button", class: `pill ${a.state}${a.id === shownAttempt ? " shown" : ""}`, title: `${outcomeWords(a)}${a.reason ? `: ${a.reason}` : ""} (show its card)`, dataset: { attempt: String(a.id) } }, `a${a.attempt} ${outcomeWords(a)}`);
        pill.addEventListener("click", () => { chosenAttempt = a.id; renderCard(); renderSchedule(); });
        return pill;
      });
    }

    function excludeButton(t) {
      const failed = t.attempts.some((a) => a.state === "aborted" || a.state === "invalid");
      if (t.block !== data.block || t.status !== "to do" || !failed) return null;
      const b = h("button", { type: "button", class: "small", dataset: { exclude: String(t.index) } }, "Exclude trial…");
      b.addEventListener("click", () => {
        const reason = h("input", { placeholder: "why it is left out (required)", value: "", "aria-label": "reason for excluding", dataset: { excludeReason: String(t.index) } });
        const ok = h("button", { type: "button", class: "danger small", dataset: { confirmExclude: String(t.index) } }, "Exclude");
        ok.addEventListener("click", async () => { await act("POST", `/api/sessions/${id}/trials/${t.index}/exclude`, { reason: reason.value }, "Not excluded"); });
        b.replaceWith(h("span", { class: "inline" }, reason, ok));
        reason.focus();
      });
      return b;
    }

    function invalidButton(t) {
      const last = [...t.attempts].reverse().find((a) => a.state === "completed" || a.state === "running");
      if (!last || (last.state === "completed" && t.block !== data.block)) return null;
      const b = h("button", { type: "button", class: "danger small", dataset: { invalidate: String(t.index) } }, "Mark invalid and repeat");
      b.addEventListener("click", () => {
        const reason = h("input", { placeholder: "why", value: "", "aria-label": "reason" });
        const ok = h("button", { type: "button", class: "danger small", dataset: { confirm: String(t.index) } }, "Confirm");
        ok.addEventListener("click", async () => { await act("POST", `/api/trials/${last.id}/invalidate`, { reason: reason.value || "marked invalid by the operator" }, "Not marked invalid"); });
        b.replaceWith(h("span", { class: "inline" }, reason, ok));
        reason.focus();
      });
      return b;
    }

    // -- the trial card: the chosen attempt, else the last one that ended ---------------------
    function allAttempts() { return [...data.trials.flatMap((t) => t.attempts), ...data.practice]; }
    // How a trial's own time kept up with the wall's: a real-time trial below 1x ran slower than
    // real time (a starved machine; its deadline misses say how often a tick started late).
    function timingWords(m) {
      if (typeof m.real_time_factor !== "number") return h("span", { class: "muted" }, "–");
      const misses = `${m.deadline_misses || 0} deadline miss${m.deadline_misses === 1 ? "" : "es"}`;
      if (!m.realtime) return `${fmt(m.real_time_factor, 1)}× real time (not paced)`;
      const slow = m.real_time_factor < 0.95;
      return h("span", { class: slow ? "bad" : "", id: slow ? "card-slow" : null }, `${fmt(m.real_time_factor, 2)}× real time${slow ? ": slower than real time" : ""}, ${misses}`);
    }

    function renderCard() {
      const ended = allAttempts().filter((a) => a.state !== "running");
      const a = ended.find((x) => x.id === chosenAttempt) || ended.reduce((best, x) => (!best || x.id > best.id ? x : best), null);
      if (!a) { trialCard.classList.add("hidden"); return; }
      const signature = `${a.id}:${a.state}:${a.metrics ? 1 : 0}`;
      if (signature === cardSignature) return;
      cardSignature = signature;
      shownAttempt = a.id;
      if (replay) { replay.pause(); replay = null; }
      trialCard.classList.remove("hidden");
      const m = a.metrics || {};
      const why = m.not_computable || {};
      const num = (key, digits, unit) => (m[key] === null || m[key] === undefined ? h("span", { class: "muted", title: why[key] || "not computed" }, "–") : `${fmt(m[key], digits)}${unit ? ` ${unit}` : ""}`);
      const trialOf = data.trials.find((t) => t.index === a.schedule_index);
      const what = trialOf ? trialLine(trialOf) : `practice: ${a.spec.task} ${a.spec.direction}`;
      const body = h("div", { id: "trial-card-body" }, h("p", { class: "muted" }, "Loading the recorded trial…"));
      const downloads = h("p", { class: "inline downloads" }, "Download: ", ...["csv", "parquet", "arrow", "mcap"].map((f) => h("a", { class: "button small", href: `/api/trials/${a.id}/file?format=${f}`, download: `${a.trial_key}.${f}`, dataset: { download: f } }, f.toUpperCase())));
      trialCard.replaceChildren(
        h("h2", {}, "Trial ", h("span", { id: "card-key" }, a.trial_key)),
        h("p", {}, h("span", { class: `pill ${a.state}`, id: "card-status" }, outcomeWords(a)), " ", what, a.reason ? h("span", { class: "why", id: "card-reason" }, ` — ${a.reason}`) : null),
        h("dl", { class: "numbers", id: "card-numbers" },
          h("dt", {}, "Completion time"), h("dd", { dataset: { metric: "completion_time_s" } }, a.state === "completed" ? num("completion_time_s", 2, "s") : h("span", { class: "muted" }, "none: not completed")),
          h("dt", {}, "MJ error"), h("dd", { dataset: { metric: "mje" } }, num("mje", 1, mjeUnit(a))),
          h("dt", {}, "MTM"), h("dd", { dataset: { metric: "mtm" } }, num("mtm", 0, MTM_UNIT)),
          h("dt", {}, "Final position error"), h("dd", { dataset: { metric: "final_position_error_m" } }, num("final_position_error_m", 3, "m")),
          h("dt", {}, "Final angle error"), h("dd", { dataset: { metric: "final_angle_error_rad" } }, num("final_angle_error_rad", 3, "rad")),
          h("dt", {}, "Time"), h("dd", { dataset: { metric: "real_time_factor" } }, timingWords(m))),
        body,
        downloads);
      showView(a, body).catch(() => {});
    }

    async function showView(a, body) {
      let view;
      try { view = await call("GET", `/api/trials/${a.id}/series?points=800`); } catch (err) { view = { error: err.message }; }
      if (shownAttempt !== a.id) return;
      if (view.error) { body.replaceChildren(h("p", { class: "error", id: "card-error", role: "alert" }, `No replay for this trial: ${view.error}`)); return; }
      const path = h("canvas", { class: "plot", id: "trial-path" });
      const top = h("canvas", { class: "topview", id: "replay-top" });
      const play = h("button", { type: "button", id: "replay-play" }, "▶ Replay");
      const scrub = h("input", { type: "range", id: "replay-scrub", min: 0, max: String(view.t_s[view.t_s.length - 1] || 0), step: "0.01", value: "0", "aria-label": "replay time" });
      const speed = h("select", { id: "replay-speed", "aria-label": "replay speed" }, ["0.25", "0.5", "1", "2", "4"].map((x) => h("option", { value: x, selected: x === "1" }, `${x}×`)));
      const clock = h("span", { class: "timer", id: "replay-time" }, "0.00 s");
      body.replaceChildren(
        h("h3", {}, "Controller modes"), modeBar(view),
        h("h3", {}, view.task === "rotation" ? "Heading against its minimum-jerk reference (dashed)" : "Lateral position against its minimum-jerk reference (dashed)"), path,
        h("div", { class: "replay" }, top, h("div", {}, h("p", { class: "inline" }, play, " ", speed, " ", clock), scrub, h("p", { class: "muted" }, "The replay draws the torque and twist plots (right) and this top view in step; the shaded band of the path is the completion window."))));
      requestAnimationFrame(() => { pathPlot(path, view); topView(top, view, 0); });
      // The live 3D view follows the replay between trials (the server puts its board where the
      // recording had it; at most ~8 times a second, and once more where the replay stops).
      let sentAt = 0, pending = null;
      const toView = (t, now = false) => {
        const go = () => { sentAt = performance.now(); pending = null; call("POST", `/api/trials/${a.id}/view`, { t_s: t }).then((r) => { if (r && r.shown) viserNote.textContent = `3D view: ${a.trial_key} at ${r.t_s.toFixed(1)} s (replay)`; }).catch(() => {}); };
        clearTimeout(pending);
        if (now || performance.now() - sentAt > 120) go(); else pending = setTimeout(go, 120);
      };
      const frame = (i, t) => {
        toView(t);
        clock.textContent = `${t.toFixed(2)} s`;
        scrub.value = String(t);
        pathPlot(path, view, t);
        topView(top, view, i);
        tauChart.clear(); twistChart.clear();
        const from = replay ? replay.index(Math.max(0, t - tauChart.window)) : 0;
        for (let k = from; k <= i; k++) {
          if (view.tau_z_nm) tauChart.push(view.t_s[k], [view.tau_z_nm[k], view.tau_x_nm[k]]);
          twistChart.push(view.t_s[k], [view.vx_mps[k], view.vy_mps[k], view.wz_radps[k]]);
        }
        const current = view.modes.filter((x) => x.t_s <= t && !String(x.mode).startsWith("end:")).pop();
        modeEl.textContent = current ? `${current.mode} (replay)` : "– (replay)";
        timerEl.textContent = `${t.toFixed(1)} s`;
      };
      replay = new Replay(view, frame);
      replay.onEnd = () => { play.textContent = "▶ Replay"; };
      play.addEventListener("click", () => {
        if (replay.playing) { replay.pause(); play.textContent = "▶ Replay"; } else { replay.play(); play.textContent = "❚❚ Pause"; }
      });
      scrub.addEventListener("input", () => { replay.pause(); play.textContent = "▶ Replay"; replay.seek(Number(scrub.value)); });
      scrub.addEventListener("change", () => toView(Number(scrub.value), true));
      speed.addEventListener("change", () => { replay.speed = Number(speed.value); });
    }

    function renderControl() {
      const control = lastControl;
      if (!control) return;
      // While a trial runs the process says "configured" (its state between trials): the trial it runs is what counts.
      const now = control.trial ? "running a trial" : control.state || "starting";
      const name = namesToggle.checked && control.controller ? ` · ${control.controller}` : "";
      controlEl.textContent = control.running ? `control: ${now}${name}` : "control process not running";
    }

    function renderSchedule() {
      const currentIndex = data.running ? data.running.schedule_index : (data.trials.find((t) => t.block === data.block && t.status !== "completed" && t.status !== "excluded") || {}).index;
      scheduleBody.replaceChildren(...data.trials.map((t) => h("tr", { class: t.index === currentIndex ? "current" : "", dataset: { index: String(t.index) } },
        h("td", {}, String(t.index)), h("td", {}, String(t.block)), h("td", {}, t.label, namesToggle.checked ? h("span", { class: "muted" }, ` ${t.controller}`) : null), h("td", {}, t.task), h("td", {}, t.direction), h("td", {}, `${t.repetition}${t.analysed ? " ★" : ""}`),
        h("td", {}, h("span", { class: `pill ${t.status === "to do" ? "" : t.status}` }, t.status), t.excluded ? h("div", { class: "muted small why", title: t.excluded.by }, `${t.excluded.by}: ${t.excluded.reason}`) : null),
        h("td", { class: "attempts" }, attemptsCell(t)), h("td", { class: "inline" }, invalidButton(t), excludeButton(t)))));
      practiceList.replaceChildren(data.practice.length ? h("p", { class: "muted" }, `Practice: ${data.practice.map((a) => `${a.spec.label} ${a.spec.task} ${a.spec.direction} (${a.state})`).join(" · ")}`) : "", h("p", { class: "muted" }, "★ analysed trial (the last two of each task type per controller)"));
    }

    async function renderTablet() {
      if (!link) link = await call("GET", `/api/participants/${data.participant_id}/link`);
      const survey = `${location.origin}${link.path}`;
      const revoke = h("button", { type: "button", id: "revoke-link", title: "A lost or shared tablet: the old link stops working at once" }, "New link (revokes this one)");
      revoke.addEventListener("click", async () => {
        if (!window.confirm(`Issue a new link for ${data.participant}? The current one stops working.`)) return;
        try {
          link = await call("POST", `/api/participants/${data.participant_id}/link/revoke`);
          show("New link issued: the old one no longer opens.", "warn");
        } catch (err) { show(`Link not revoked: ${err.message}`, "bad"); return; }
        renderTablet().catch(() => {});
      });
      tabletCard.replaceChildren(h("h2", {}, "Participant's tablet"),
        h("div", { class: "grid2" },
          h("div", { class: "qr" }, h("img", { src: `/api/participants/${data.participant_id}/link/qr.svg?v=${link.version}`, alt: "QR code of the participant's survey link", id: "qr" })),
          h("div", {}, h("p", {}, "Survey: ", h("a", { href: survey, target: "_blank", id: "survey-link" }, "open")), h("p", {}, "Leader's instructions: ", h("a", { href: `${survey}/leader`, target: "_blank", id: "leader-link" }, "open")), h("p", { class: "muted" }, `Participant ${data.participant}. The link opens only this participant's survey and instructions, until the session is complete.`), h("p", {}, revoke))));
    }

    const refresh = serialized(load);
    async function load() {
      let notes, control;
      try {
        [data, notes, control] = await Promise.all([call("GET", `/api/sessions/${id}`), call("GET", `/api/sessions/${id}/notes`), call("GET", "/api/control")]);
      } catch (err) {
        if (err.status !== 401) show(`Cannot load session ${id}: ${err.message}`, "bad");
        return;
      }
      applyControl(control);
      head.replaceChildren(h("p", {}, h("a", { href: "#/" }, "Studies"), " / ", h("a", { href: `#/study/${data.study}` }, data.study), " / ", data.participant), h("h1", {}, `Session of ${data.participant}`));
      const at = data.states.indexOf(data.state);
      steps.replaceChildren(...data.states.map((x, i) => h("span", { class: `pill ${i < at ? "done" : i === at ? "current" : ""}` }, x)));
      const signature = JSON.stringify([data.state, data.running && data.running.id, data.can_advance, data.waiting_for, data.trials.map((t) => t.status + t.attempts.length), data.practice.length, !!(state.latch && state.latch.latched)]);
      if (signature !== lastSignature) { lastSignature = signature; action.replaceChildren(actionPanel()); }
      renderCard();
      renderSchedule();
      if (!tabletCard.childElementCount) renderTablet().catch(() => {});
      notesList.replaceChildren(...notes.slice().reverse().map((n) => h("li", {}, h("span", { class: "muted" }, `${n.at.slice(11, 19)} ${n.by}${n.trial_key ? ` during ${n.trial_key}` : ""}: `), n.text)));
      lastControl = control;
      renderControl();
      setViser(control.viser_port);
      if (!data.running) modeEl.textContent = "–";
    }

    function onTelemetry(d) {
      // This session's trials only (keys are "<study>-<participant>-..."); a fast simulated trial
      // can stream before this page has re-read the session and seen it running.
      if (!data || !d.trial_id || !d.trial_id.startsWith(`${data.study}-${data.participant}-`)) return;
      if (replay && replay.playing) replay.pause();
      if (telemetryTrial !== d.trial_id) {
        telemetryTrial = d.trial_id; tauChart.clear(); twistChart.clear();
        live.x_m = []; live.y_m = []; live.yaw_rad = [];
        if (viserPort) viserNote.textContent = `viser on port ${viserPort}`;  // live again
      }
      if (d.board_pose.length === 7 && live.x_m.length < 4000) {
        live.x_m.push(d.board_pose[0]); live.y_m.push(d.board_pose[1]);
        live.yaw_rad.push(2 * Math.atan2(d.board_pose[5], d.board_pose[6]));
        drawLive();
      }
      modeEl.textContent = d.mode;
      timerEl.textContent = `${d.t.toFixed(1)} s`;
      // Real time, honestly: the trial's time over the wall's, and its late ticks so far.
      if (d.realtime && d.wall_s > 0.5) {
        const factor = d.t / d.wall_s;
        realEl.textContent = `${factor.toFixed(2)}× real time · ${d.deadline_misses} deadline misses`;
        realEl.className = factor < 0.95 ? "bad" : "muted";
      } else {
        realEl.textContent = d.realtime ? "" : "not paced (faster than real time)";
        realEl.className = "muted";
      }
      if (d.wrench.length === 6) tauChart.push(d.t, [d.wrench[5], d.wrench[3]]);
      if (d.board_twist.length === 6) twistChart.push(d.t, [d.board_twist[0], d.board_twist[1], d.board_twist[5]]);
    }

    function onHello(d) {
      if (d.thresholds) tauChart.setThresholds([{ value: d.thresholds.tau_z_nm, color: "#b42318" }, { value: d.thresholds.tau_x_nm, color: "#1f5fa8" }]);
      if (d.control) setViser(d.control.viser_port);
    }

    // The wall-clock fallback of the trial timer (before telemetry arrives, or without it).
    const tick = setInterval(() => {
      if (!document.body.contains(timerEl)) { clearInterval(tick); return; }
      if (data && data.running && telemetryTrial !== data.running.trial_key && data.running.started_at) {
        const iso = /Z|[+-]\d\d:\d\d$/.test(data.running.started_at) ? data.running.started_at : `${data.running.started_at}Z`;
        timerEl.textContent = `${Math.max(0, (Date.now() - Date.parse(iso)) / 1000).toFixed(1)} s`;
      }
    }, 200);

    // The control status (its 3D view's port, the latch) is read again every 5 s, so that a
    // control process or server that restarted without any change to announce is followed.
    const watchControl = setInterval(async () => {
      if (!document.body.contains(viserFrame)) { clearInterval(watchControl); return; }
      try { const control = await call("GET", "/api/control"); setViser(control.viser_port); applyControl(control); } catch (err) { /* shown by the connection badge */ }
    }, 5000);

    refresh();
    return { refresh, onTelemetry, onHello, readsControl: true };
  }

  // -- router -------------------------------------------------------------------------------
  async function route() {
    const [path, query] = (location.hash.slice(1) || "/").split("?");
    const params = new URLSearchParams(query || "");
    const parts = path.split("/").filter(Boolean);
    hideBanner();
    if (parts[0] === "login") { state.view = loginView(params); return; }
    if (!state.me && !(await whoami())) { toLogin(); return; }
    openStream();
    refreshLatch();
    if (parts[0] === "study" && parts[1]) state.view = studyView(decodeURIComponent(parts[1]));
    else if (parts[0] === "session" && /^\d+$/.test(parts[1] || "")) state.view = sessionView(Number(parts[1]));
    else state.view = studiesView();
  }
  window.addEventListener("hashchange", route);
  route();
})();
