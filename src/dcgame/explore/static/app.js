// dcgame explore: controls -> one job per tab on the local server -> uPlot views.
// Every number drawn comes from the server's summary (the part2_summary.csv columns) or traces.
"use strict";

(function () {
  const $ = (sel) => document.querySelector(sel);
  const byTestId = (id) => document.querySelector(`[data-testid="${id}"]`);
  // State-changing requests: the server accepts only a JSON content type from its own origin.
  const POST_JSON = { method: "POST", headers: { "Content-Type": "application/json" }, body: "{}" };
  const session = (window.crypto && crypto.randomUUID)
    ? crypto.randomUUID().replace(/[^A-Za-z0-9-]/g, "")
    : "s" + Math.random().toString(36).slice(2) + Date.now().toString(36);
  let controls = []; // every [data-param] element, once the component knobs are built
  const statusEl = byTestId("status");
  const progressEl = byTestId("progress");
  const plots = {};
  let info = null;
  let lastResult = null;
  let jobToken = 0;
  let trajToken = 0;
  let debounce = null;
  let lastChange = -1e9;
  const QUIET_MS = 120; // changes closer together than this are one job (a dragged slider)
  let pendingRestart = false;

  function restart() {
    if (!pendingRestart) return;
    pendingRestart = false;
    startJob();
  }

  function setStatus(state, text) {
    statusEl.dataset.state = state;
    statusEl.textContent = text;
  }

  function fmt(v, digits) {
    if (v === null || v === undefined) return "";
    if (typeof v !== "number") return String(v);
    return Number.isInteger(v) ? String(v) : String(Number(v.toPrecision(digits || 6)));
  }

  // ---------------------------------------------------------------- controls and the URL

  function currentQuery() {
    const q = new URLSearchParams();
    for (const el of controls) {
      if (el.closest(".hidden")) continue;
      if (el.dataset.param === "H" && $("#H-row").hidden) continue;
      q.set(el.dataset.param, el.value.trim());
    }
    return q;
  }

  function showOutputs() {
    $("#beta-out").textContent = byTestId("beta").value;
    $("#H-out").textContent = byTestId("H").value;
    $("#seeds-out").textContent = byTestId("seeds").value;
  }

  // Detector rules and remedies, with one control per main parameter (from /api/info); a
  // parameter shared by several rules (h) is one control shown for each of them.
  function buildKnobs(list, containerId) {
    const box = $(containerId);
    const rows = {};
    for (const item of list) {
      for (const k of item.knobs) {
        if (!rows[k.name]) {
          const row = document.createElement("label");
          row.className = "row knob hidden";
          row.dataset.for = "";
          row.append(k.label + " ");
          let input;
          if (k.kind === "choice") {
            input = document.createElement("select");
            for (const c of k.choices) {
              const opt = document.createElement("option");
              opt.value = c;
              opt.textContent = c;
              input.appendChild(opt);
            }
          } else {
            input = document.createElement("input");
            input.type = "number";
            input.min = k.low;
            input.max = k.high;
            input.step = k.step;
          }
          input.dataset.param = k.name;
          input.setAttribute("data-testid", k.name);
          input.value = k.default;
          row.appendChild(input);
          box.appendChild(row);
          rows[k.name] = row;
        }
        rows[k.name].dataset.for += " " + item.name;
      }
    }
  }

  function fillSelect(testid, list) {
    const sel = byTestId(testid);
    for (const item of list) {
      const opt = document.createElement("option");
      opt.value = item.name;
      opt.textContent = item.name.replace(/_/g, " ");
      sel.appendChild(opt);
    }
  }

  function componentsChanged() {
    const detector = byTestId("detector").value;
    const remedy = byTestId("remedy").value;
    for (const row of document.querySelectorAll("#detector-knobs .knob")) {
      row.classList.toggle("hidden", !row.dataset.for.split(" ").includes(detector));
    }
    for (const row of document.querySelectorAll("#remedy-knobs .knob")) {
      row.classList.toggle("hidden", !row.dataset.for.split(" ").includes(remedy));
    }
    // β and β_fixed: for the rules that read β (tempered Bayes, imm), as the server lists them
    for (const row of document.querySelectorAll(".beta-only")) {
      row.classList.toggle("hidden", !info.beta_rules.includes(detector));
    }
  }

  function scheduleChanged() {
    const name = byTestId("schedule").value;
    const s = info.schedules.find((x) => x.name === name);
    $("#H-row").hidden = !(s && s.H !== null);
    if (s && s.H !== null && !byTestId("H").dataset.touched) byTestId("H").value = s.H;
  }

  function applyDefaults() {
    const d = info.defaults;
    fillSelect("detector", info.detectors);
    fillSelect("remedy", info.remedies);
    buildKnobs(info.detectors, "#detector-knobs");
    buildKnobs(info.remedies, "#remedy-knobs");
    controls = Array.from(document.querySelectorAll("[data-param]"));
    const sel = byTestId("schedule");
    for (const s of info.schedules) {
      const opt = document.createElement("option");
      opt.value = s.name;
      opt.textContent = s.name + " (" + s.kind + ")";
      sel.appendChild(opt);
    }
    $("#schedule-row").hidden = info.schedules.length < 2;
    byTestId("H").max = info.horizon;
    const url = new URLSearchParams(window.location.search);
    for (const el of controls) {
      const name = el.dataset.param;
      let value = name in d ? d[name] : undefined;
      if (name === "r_s") value = d.r_s.join(", ");
      if (value === undefined && el.tagName === "SELECT" && el.options.length) value = el.options[0].value;
      if (url.has(name)) value = url.get(name);
      if (value === null || value === undefined) continue;
      if (el.type === "range") {
        // a value outside the slider's range widens it, so a shared URL shows what it asked for
        const x = Number(value);
        if (Number.isFinite(x) && x > Number(el.max)) el.max = x;
        if (Number.isFinite(x) && x < Number(el.min)) el.min = x;
      }
      el.value = value;
      if (url.has(name)) el.dataset.touched = "1";
    }
    scheduleChanged();
    componentsChanged();
    showOutputs();
    byTestId("traj-seed").value = url.get("seed") || byTestId("seed_start").value;
  }

  // ---------------------------------------------------------------- jobs

  async function startJob() {
    const token = ++jobToken;
    const q = currentQuery();
    history.replaceState(null, "", "?" + q.toString());
    setStatus("running", "computing… 0 %");
    progressEl.value = 0;
    let response;
    try {
      response = await fetch("/api/jobs?session=" + session + "&" + q.toString(), POST_JSON);
    } catch (err) {
      if (token === jobToken) setStatus("error", "server unreachable");
      return;
    }
    if (token !== jobToken) return;
    if (!response.ok) {
      setStatus("error", (await response.text()).trim());
      return;
    }
    const job = await response.json();
    poll(job.job, job.version, token);
  }

  // Long polls: the server answers as soon as the job's state or progress changes (or after 1 s).
  async function poll(id, version, token) {
    while (token === jobToken) {
      let data;
      try {
        const r = await fetch("/api/jobs/" + id + "?session=" + session + "&since=" + version);
        if (!r.ok) {
          if (token === jobToken) setStatus("error", (await r.text()).trim());
          return;
        }
        data = await r.json();
      } catch (err) {
        if (token === jobToken) setStatus("error", "server unreachable");
        return;
      }
      if (token !== jobToken) return;
      progressEl.value = data.progress;
      if (data.state === "done") {
        progressEl.value = 1;
        render(data.result);
        setStatus("done", `done: ${data.result.n_trajectories} trajectories in ${data.elapsed_s.toFixed(2)} s`);
        return;
      }
      if (data.state === "error") {
        setStatus("error", data.error);
        return;
      }
      if (data.state === "cancelled") {
        // Not superseded by this page (the token is current): the server abandoned it because a
        // hidden tab's throttled timers stopped polling. Start it again once the tab is visible.
        pendingRestart = true;
        setStatus("idle", "paused while the tab was hidden");
        if (document.visibilityState === "visible") restart();
        return;
      }
      setStatus("running", (data.note ? data.note + "; " : "") + `computing… ${Math.round(100 * data.progress)} %`);
      version = data.version;
    }
  }

  // A change after a quiet spell starts its job at once (a key press, a click); changes that
  // follow closely (a dragged slider) start one job when they pause for QUIET_MS.
  function schedule() {
    showOutputs();
    clearTimeout(debounce);
    const now = performance.now();
    const quiet = now - lastChange > QUIET_MS;
    lastChange = now;
    if (quiet) startJob();
    else debounce = setTimeout(startJob, QUIET_MS);
  }

  // ---------------------------------------------------------------- drawing

  function columns(summary) {
    const idx = {};
    summary.columns.forEach((c, i) => { idx[c] = i; });
    return idx;
  }

  function seriesOf(summary, scenario, column) {
    const idx = columns(summary);
    return summary.rows.filter((r) => r[idx.scenario] === scenario).map((r) => r[idx[column]]);
  }

  function draw(testid, opts, data) {
    const el = byTestId(testid);
    if (plots[testid]) plots[testid].destroy();
    el.textContent = "";
    opts.width = Math.max(300, el.clientWidth || 430);
    opts.height = 260;
    opts.legend = { live: false };
    plots[testid] = new uPlot(opts, data, el);
    el.dataset.values = JSON.stringify(data);
    el.dataset.version = String((Number(el.dataset.version) || 0) + 1);
  }

  // r_s on a log axis, spanning the grid (not whole decades)
  const logX = { x: { time: false, distr: 3, range: (u, lo, hi) => [lo / 1.2, hi * 1.2] } };
  const line = (label, stroke, extra) => Object.assign({ label, stroke, width: 2, spanGaps: true }, extra || {});
  const dash = (label, stroke) => line(label, stroke, { width: 1, dash: [6, 4] });
  const dots = (label, stroke) => line(label, stroke, { width: 1, dash: [2, 3] });

  function render(result) {
    lastResult = result;
    const s = result.summary;
    const ref = result.scenarios.reference;
    const sw = result.scenarios.switching;
    const x = seriesOf(s, ref, "r_s");
    const hundred = x.map(() => 100);
    const get = (scen, col) => seriesOf(s, scen, col);
    draw("cost-plot", {
      scales: logX,
      axes: [{ label: "r_s" }, { label: "relative cost %" }],
      series: [{ label: "r_s" },
        line(ref + " median", "#1f77b4"), dash("q25", "#1f77b4"), dash("q75", "#1f77b4"),
        dots("CI low", "#1f77b4"), dots("CI high", "#1f77b4"),
        line(sw + " median", "#d62728"), dash("q25", "#d62728"), dash("q75", "#d62728"),
        dots("CI low", "#d62728"), dots("CI high", "#d62728"),
        line("100 %", "#888", { width: 1 })],
    }, [x, get(ref, "cost_median"), get(ref, "cost_q25"), get(ref, "cost_q75"),
      get(ref, "cost_median_ci_low"), get(ref, "cost_median_ci_high"),
      get(sw, "cost_median"), get(sw, "cost_q25"), get(sw, "cost_q75"),
      get(sw, "cost_median_ci_low"), get(sw, "cost_median_ci_high"), hundred]);
    draw("delay-plot", {
      scales: logX,
      axes: [{ label: "r_s" }, { label: "steps" }],
      series: [{ label: "r_s" }, line(sw + " median", "#d62728"), dash("q25", "#d62728"), dash("q75", "#d62728"),
        dots("CI low", "#555"), dots("CI high", "#555")],
    }, [x, get(sw, "delay_median"), get(sw, "delay_q25"), get(sw, "delay_q75"),
      get(sw, "delay_median_ci_low"), get(sw, "delay_median_ci_high")]);
    renderDetection(s, sw, result.precheck || []);
    const pct = (col) => get(sw, col).map((v) => (v === null ? null : 100 * v));
    draw("reversal-plot", {
      scales: Object.assign({ y: { range: [0, 100] } }, logX),
      axes: [{ label: "r_s" }, { label: "% of seeds" }],
      series: [{ label: "r_s" }, line(sw + " share", "#2ca02c", { points: { show: true, size: 6 } }),
        dots("CI low", "#2ca02c"), dots("CI high", "#2ca02c")],
    }, [x, pct("reversal_share"), pct("reversal_share_ci_low"), pct("reversal_share_ci_high")]);
    renderTable(s);
    byTestId("command").textContent = result.command;
    const sel = byTestId("traj-rs");
    const keep = sel.value;
    sel.textContent = "";
    for (const r of x) {
      const opt = document.createElement("option");
      opt.value = String(r);
      opt.textContent = String(r);
      sel.appendChild(opt);
    }
    sel.value = x.map(String).includes(keep) ? keep : String(x[x.length - 1]);
    fetchTrajectory();
  }

  // What the detector did with the switches, pooled over r_s (docs/detectors.md: detected,
  // pre-held and missed; delays over detected switches only), and the pre-check's warnings.
  function renderDetection(summary, scenario, precheck) {
    const col = (name) => summary.columns.indexOf(name);
    const rows = summary.rows.filter((r) => r[col("scenario")] === scenario);
    let n = 0, det = 0, pre = 0, miss = 0;
    const delays = [];
    for (const r of rows) {
      const k = r[col("switches")] || 0;
      n += k;
      det += k * (r[col("detected_share")] || 0);
      pre += k * (r[col("preheld_share")] || 0);
      miss += k * (r[col("missed_share")] || 0);
      if (r[col("switch_delay_median")] !== null) delays.push(r[col("switch_delay_median")]);
    }
    const pc = (v) => (n ? Math.round((100 * v) / n) + "%" : "n/a");
    let text = n === 0 ? `${scenario}: no switch`
      : `${scenario}: ${n} switches, ${pc(det)} detected, ${pc(pre)} pre-held, ${pc(miss)} missed; ` +
        (delays.length ? `median delay over detected switches ${Math.min(...delays)}–${Math.max(...delays)} steps`
          : "no switch detected, so no delay");
    if (n && (pre + miss) / n > 0.5) text += " — warning: most switches were not detected";
    byTestId("detection").textContent = text;
    const list = byTestId("precheck");
    list.textContent = "";
    for (const line of precheck) {
      const li = document.createElement("li");
      li.textContent = "pre-check: " + line;
      list.appendChild(li);
    }
  }

  function renderTable(summary) {
    const table = byTestId("summary-table");
    table.textContent = "";
    const head = table.insertRow();
    for (const c of summary.columns) {
      const th = document.createElement("th");
      th.textContent = c;
      head.appendChild(th);
    }
    for (const row of summary.rows) {
      const tr = table.insertRow();
      for (const v of row) tr.insertCell().textContent = fmt(v, 6);
    }
  }

  async function fetchTrajectory() {
    if (!lastResult) return;
    const token = ++trajToken;
    const q = new URLSearchParams(lastResult.params);
    q.set("seed", byTestId("traj-seed").value || lastResult.params.seed_start);
    q.set("traj_r_s", byTestId("traj-rs").value);
    let data;
    try {
      const r = await fetch("/api/trajectory?" + q.toString());
      if (token !== trajToken) return;
      if (!r.ok) {
        setStatus("error", (await r.text()).trim());
        return;
      }
      data = await r.json();
    } catch (err) {
      return;
    }
    if (token !== trajToken) return;
    const [ref, sw] = data.scenarios;
    const M = Math.max(1, info.modes.length - 1);
    $("#traj-caption").textContent =
      `Seed ${data.seed}, r_s = ${data.r_s}: ${sw.name} (relative cost ${fmt(sw.relative_cost_pct, 4)} %, ` +
      `delay ${sw.aggregate_delay === null ? "— (a switch was not detected)" : fmt(sw.aggregate_delay, 4)}) and ${ref.name} (relative cost ${fmt(ref.relative_cost_pct, 4)} %)`;
    draw("trajectory-plot", {
      scales: { x: { time: false }, p: { range: [0, 1.05] }, n: { distr: 3 } },
      axes: [{ label: "step k" }, { scale: "p", label: "belief / mode" },
        { scale: "n", side: 1, label: "‖x‖, ‖K‖", grid: { show: false } }],
      series: [{ label: "k" },
        line("π(θ_k)", "#d62728", { scale: "p", width: 1.5 }),
        line(M === 1 ? "θ_k" : "θ_k / " + M, "#444", { scale: "p", width: 1, paths: uPlot.paths.stepped({ align: 1 }) }),
        line("‖x‖ " + sw.name, "#9467bd", { scale: "n", width: 1 }),
        line("‖x‖ " + ref.name, "#1f77b4", { scale: "n", width: 1 }),
        line("‖K‖", "#ff7f0e", { scale: "n", width: 1 })],
    }, [data.k, sw.belief_true, sw.mode.map((m) => m / M), sw.norm_x, ref.norm_x, sw.gain_norm]);
  }

  // ---------------------------------------------------------------- wiring

  async function init() {
    try {
      const r = await fetch("/api/info");
      info = await r.json();
    } catch (err) {
      setStatus("error", "server unreachable");
      return;
    }
    $("#title").textContent = info.title;
    applyDefaults();
    for (const el of controls) {
      el.addEventListener(el.type === "range" ? "input" : "change", () => {
        el.dataset.touched = "1";
        if (el.dataset.param === "schedule") scheduleChanged();
        if (el.dataset.param === "detector" || el.dataset.param === "remedy") componentsChanged();
        schedule();
      });
    }
    byTestId("traj-seed").addEventListener("change", fetchTrajectory);
    byTestId("traj-rs").addEventListener("change", fetchTrajectory);
    document.addEventListener("visibilitychange", () => {
      if (document.visibilityState === "visible") restart();
    });
    // A keep-alive fetch outlives the page, and carries the JSON content type the server asks of
    // every state-changing request (a beacon's content type cannot be JSON without a pre-flight).
    window.addEventListener("pagehide", () =>
      fetch("/api/cancel?session=" + session, { ...POST_JSON, keepalive: true }).catch(() => {}));
    window.addEventListener("resize", () => {
      for (const [id, u] of Object.entries(plots)) u.setSize({ width: byTestId(id).clientWidth, height: 260 });
    });
    startJob();
  }

  window.dcgameExplore = { session, current: () => lastResult };
  init();
})();
