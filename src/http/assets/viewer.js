// chs fleet viewer. Plain ES2020, no dependencies, works offline.
//
// It talks to the same API as any client: REST for the session list, creation and probes,
// and the session WebSocket (`/v1/sessions/{id}/ws`) for the live state. The map is drawn
// once into an offscreen layer (and patched cell by cell on `map_delta`); agents are drawn
// over it on the next animation frame after new state arrives.
//
// For tests: #step, #seq and #arrived hold plain numbers, #status one of
// loading | connecting | live | reconnecting | closed | idle | error,
// document.body.dataset.step the step and document.title "chs · step N".
(function () {
  'use strict';

  // ---------------------------------------------------------------- constants

  const RGB = {
    free: [248, 248, 244],
    blocked: [48, 54, 61],
    unknown: [163, 168, 176],
    hiddenSmall: [112, 117, 125], // a true obstacle not yet seen, when cells are too small to hatch
  };
  const HATCH = 'rgba(45, 50, 58, 0.9)';
  const GRID = 'rgba(0, 0, 0, 0.07)';
  const REASON_COLOR = { crowded: '#f59e0b', loop: '#d946ef', no_path: '#ef4444' };
  const REASONS = ['dstar', 'crowded', 'loop', 'no_path'];
  const SHIELD_COLOR = '#facc15';
  const ARRIVED_COLOR = '#9ca3af';
  const BACKOFF_S = [1, 2, 4, 8, 10];
  const PING_MS = 20000;
  const SILENT_MS = 50000; // no message at all for this long: the socket is dead
  const LOG_MAX = 40;

  const $ = (id) => document.getElementById(id);
  const el = {
    status: $('status'), select: $('session-select'), refresh: $('btn-refresh'), info: $('session-info'),
    step: $('step'), seq: $('seq'), arrived: $('arrived'), total: $('agents-total'),
    mapVersion: $('map-version'), clock: $('clock-state'), shieldStep: $('shield-step'),
    shieldTotal: $('shield-total'), controls: $('controls'), externalNote: $('external-note'),
    play: $('btn-play'), pause: $('btn-pause'), tick: $('btn-step'), speed: $('speed'),
    truthToggle: $('truth-toggle'), optTruth: $('opt-truth'), optPaths: $('opt-paths'), optGoals: $('opt-goals'),
    message: $('message'), newDetails: $('new-details'), form: $('new-form'), formError: $('form-error'),
    fName: $('f-name'), fGenerator: $('f-generator'), fWidth: $('f-width'), fHeight: $('f-height'),
    fDensity: $('f-density'), fDensityRow: $('f-density-row'), fAgents: $('f-agents'), fSeed: $('f-seed'),
    fRun: $('f-run'), fSubmit: $('f-submit'), log: $('log'),
    stage: $('stage'), banner: $('banner'), canvas: $('map'), placeholder: $('placeholder'), tooltip: $('tooltip'),
  };
  const counts = {};
  REASONS.forEach((r) => { counts[r] = $('count-' + r); });

  // ---------------------------------------------------------------- URL and token

  const query = new URLSearchParams(location.search);
  const token = query.get('token');
  const pathMatch = location.pathname.match(/^\/sessions\/([^/]+)\/?$/);
  let sessionId = pathMatch ? decodeURIComponent(pathMatch[1]) : null;

  function pageUrl(id) {
    return '/sessions/' + encodeURIComponent(id) + (token ? '?token=' + encodeURIComponent(token) : '');
  }
  function sessionPath(suffix) {
    return '/v1/sessions/' + encodeURIComponent(sessionId) + (suffix || '');
  }

  // ---------------------------------------------------------------- state

  const S = {
    session: null, config: null, agents: [], byId: new Map(),
    agentAt: new Map(), goalAt: new Map(), // "row,col" -> agent
    width: 0, height: 0, known: null, truth: null, mapVersion: 0, // known: 0 free, 1 blocked, 2 unseen
    step: 0, seq: 0, done: false, running: false, interval: 200,
    reasonCounts: { dstar: 0, crowded: 0, loop: 0, no_path: 0 },
    shielded: new Set(), lastAction: new Map(),
    shieldBase: 0, shieldBaseStep: -1, shieldByStep: new Map(), shieldExtra: 0,
    haveSnapshot: false, colorIndex: new Map(), colors: new Map(),
    hover: null, mouse: null,
  };
  const conn = {
    ws: null, attempt: 0, timer: null, countdown: null, pingTimer: null, lastHeard: 0, nonce: 0,
    everConnected: false, closedForGood: false, resyncPending: false, mapSyncing: false, mapSyncAgain: false,
  };
  const view = { cell: 1, dpr: 1 };
  const layer = document.createElement('canvas'); // the map, at the canvas' resolution
  const tiny = document.createElement('canvas'); // the map, one pixel per cell
  let hatchPattern = null;

  // ---------------------------------------------------------------- REST

  class ApiError extends Error {
    constructor(status, problem, text) {
      super(describeProblem(problem) || text || 'HTTP ' + status);
      this.status = status;
      this.problem = problem;
    }
  }

  /** `detail` of a problem+json body, with its field and agent. */
  function describeProblem(p) {
    if (!p || typeof p !== 'object') return '';
    let s = String(p.detail || p.title || '');
    if (p.field) s += ' (field: ' + p.field + ')';
    if (p.agent) s += ' (agent: ' + p.agent + ')';
    return s;
  }

  async function api(path, options = {}) {
    const headers = { Accept: 'application/json' };
    if (token) headers.Authorization = 'Bearer ' + token;
    const init = { method: options.method || 'GET', headers, cache: 'no-store' };
    if (options.body !== undefined) {
      headers['Content-Type'] = 'application/json';
      init.body = JSON.stringify(options.body);
    }
    const res = await fetch(path, init);
    const text = await res.text();
    let data = null;
    if (text) {
      try { data = JSON.parse(text); } catch (_) { data = null; }
    }
    if (!res.ok) throw new ApiError(res.status, data, text.slice(0, 200));
    return data;
  }

  /** Every session, newest last (the list is oldest first; fetch the last page). */
  async function loadSessions() {
    let list = await api('/v1/sessions?limit=200');
    if (list.total > list.sessions.length) {
      list = await api('/v1/sessions?limit=200&offset=' + Math.max(0, list.total - 200));
    }
    return list.sessions || [];
  }

  // ---------------------------------------------------------------- page chrome

  function setStatus(s) {
    el.status.textContent = s;
    el.status.dataset.status = s;
    document.body.dataset.status = s;
    updateControls();
  }

  function showBanner(text, closed) {
    el.banner.textContent = text;
    el.banner.classList.toggle('closed', !!closed);
    el.banner.hidden = false;
  }
  function hideBanner() { el.banner.hidden = true; }

  let messageTimer = null;
  function showMessage(text, info) {
    el.message.textContent = text;
    el.message.classList.toggle('info', !!info);
    el.message.hidden = false;
    clearTimeout(messageTimer);
    messageTimer = setTimeout(() => { el.message.hidden = true; }, 10000);
  }

  function log(text, step) {
    if (!el.log) return;
    const li = document.createElement('li');
    li.textContent = 'step ' + (step === undefined ? S.step : step) + ': ' + text;
    el.log.prepend(li);
    while (el.log.children.length > LOG_MAX) el.log.lastChild.remove();
  }

  function showPlaceholder(text) {
    el.placeholder.textContent = text;
    el.placeholder.hidden = !text;
    el.canvas.hidden = !!text;
  }

  function sessionLabel(s) {
    const name = s.name || s.id.slice(0, 8);
    return name + ' · ' + s.world + ' ' + s.width + '×' + s.height + ' · ' + s.agents +
      ' agents · step ' + s.step + (s.done ? ' · done' : '');
  }

  function fillPicker(sessions) {
    const opts = [];
    const first = document.createElement('option');
    first.value = '';
    first.textContent = sessions.length ? '— choose a session —' : '(no sessions)';
    opts.push(first);
    const newest = sessions.slice().sort((a, b) => b.created_at - a.created_at);
    if (sessionId && !newest.some((s) => s.id === sessionId)) {
      const o = document.createElement('option');
      o.value = sessionId;
      o.textContent = sessionId;
      opts.push(o);
    }
    for (const s of newest) {
      const o = document.createElement('option');
      o.value = s.id;
      o.textContent = sessionLabel(s);
      opts.push(o);
    }
    el.select.replaceChildren(...opts);
    el.select.value = sessionId || '';
  }

  async function refreshPicker() {
    try {
      const sessions = await loadSessions();
      fillPicker(sessions);
      return sessions;
    } catch (e) {
      showMessage('Could not list sessions: ' + e.message);
      return null;
    }
  }

  function renderInfo() {
    const s = S.session;
    if (!s) { el.info.replaceChildren(); return; }
    const lines = [
      s.name || '(unnamed)',
      s.world + ' world · ' + s.width + '×' + s.height + ' · ' + s.agents + ' agents',
      'id ' + s.id,
    ];
    el.info.replaceChildren(...lines.map((t) => {
      const d = document.createElement('div');
      d.textContent = t;
      return d;
    }));
  }

  function updateStats() {
    let arrived = 0;
    for (const a of S.agents) if (a.arrived) arrived++;
    el.step.textContent = String(S.step);
    el.seq.textContent = String(S.seq);
    el.arrived.textContent = String(arrived);
    el.total.textContent = String(S.agents.length);
    el.mapVersion.textContent = String(S.mapVersion);
    for (const r of REASONS) counts[r].textContent = String(S.reasonCounts[r] || 0);
    el.shieldStep.textContent = String(S.shielded.size);
    el.shieldTotal.textContent = String(S.shieldBase + S.shieldExtra);
    document.body.dataset.step = String(S.step);
    // Where every agent is, for tests that check that agents move.
    document.body.dataset.positions = S.agents
      .map(function (a) { return a.position.row + ',' + a.position.col; }).join(';');
    document.title = 'chs · step ' + S.step;
  }

  function isSimulated() { return !!S.session && S.session.world === 'simulated'; }
  function isLive() { return el.status.dataset.status === 'live' && !!conn.ws && conn.ws.readyState === 1; }

  function updateControls() {
    const sim = isSimulated();
    const live = isLive();
    el.controls.hidden = !sim;
    el.externalNote.hidden = !S.session || sim;
    el.truthToggle.hidden = !S.truth;
    el.play.disabled = !live || S.running || S.done;
    el.pause.disabled = !live || !S.running;
    el.tick.disabled = !live || S.done;
    el.speed.disabled = !live;
    el.play.classList.toggle('on', S.running);
    setSpeedValue(S.interval);
    if (!S.session) el.clock.textContent = '–';
    else if (!sim) el.clock.textContent = 'external controller';
    else if (S.done) el.clock.textContent = 'episode over';
    else el.clock.textContent = S.running ? 'running · ' + S.interval + ' ms' : 'paused';
  }

  /** Selects `ms` in the interval list, adding it when it is not one of the presets. */
  function setSpeedValue(ms) {
    const v = String(ms);
    if (![...el.speed.options].some((o) => o.value === v)) {
      const o = document.createElement('option');
      o.value = v;
      o.textContent = v + ' ms';
      el.speed.append(o);
    }
    el.speed.value = v;
  }

  // ---------------------------------------------------------------- fleet state

  /** The agent's colour: golden-angle hues in order of first sight (stable per page). */
  function colorOf(id) {
    let c = S.colors.get(id);
    if (!c) {
      if (!S.colorIndex.has(id)) S.colorIndex.set(id, S.colorIndex.size);
      const hue = (S.colorIndex.get(id) * 137.508) % 360;
      c = { solid: 'hsl(' + hue.toFixed(1) + ', 75%, 50%)', faint: 'hsla(' + hue.toFixed(1) + ', 75%, 45%, 0.6)' };
      S.colors.set(id, c);
    }
    return c;
  }

  const key = (p) => p.row + ',' + p.col;

  function setAgents(list) {
    S.agents = Array.isArray(list) ? list : [];
    S.byId = new Map();
    S.agentAt = new Map();
    S.goalAt = new Map();
    for (const a of S.agents) {
      colorOf(a.id);
      S.byId.set(a.id, a);
      S.agentAt.set(key(a.position), a);
      if (!a.arrived) S.goalAt.set(key(a.goal), a);
    }
  }

  function countsFromAgents() {
    for (const r of REASONS) S.reasonCounts[r] = 0;
    for (const a of S.agents) {
      if (a.active && a.reason in S.reasonCounts) S.reasonCounts[a.reason]++;
    }
  }

  function countsFromActions(actions) {
    for (const r of REASONS) S.reasonCounts[r] = 0;
    S.shielded = new Set();
    S.lastAction = new Map();
    for (const act of actions || []) {
      if (act.reason in S.reasonCounts) S.reasonCounts[act.reason]++;
      if (act.shielded) S.shielded.add(act.id);
      S.lastAction.set(act.id, act);
    }
  }

  /** Shield interventions: the server's count at a step (metrics) plus what came later. */
  function recordShield(step, n) {
    if (step <= S.shieldBaseStep) return;
    const prev = S.shieldByStep.get(step) || 0;
    S.shieldByStep.set(step, n);
    S.shieldExtra += n - prev;
  }

  async function loadShieldBase() {
    try {
      const m = await api(sessionPath('/metrics'));
      S.shieldBase = m.shield_interventions || 0;
      S.shieldBaseStep = m.steps;
      for (const [step, n] of S.shieldByStep) {
        if (step <= m.steps) { S.shieldExtra -= n; S.shieldByStep.delete(step); }
      }
      updateStats();
    } catch (_) { /* counts since the page opened, then */ }
  }

  // ---------------------------------------------------------------- map

  function parseRows(rows, blockedOnly) {
    const g = new Uint8Array(S.width * S.height).fill(blockedOnly ? 0 : 2);
    for (let r = 0; r < Math.min(rows.length, S.height); r++) {
      const row = rows[r];
      for (let c = 0; c < Math.min(row.length, S.width); c++) {
        const ch = row.charCodeAt(c);
        if (ch === 35) g[r * S.width + c] = 1; // '#'
        else if (ch === 46) g[r * S.width + c] = 0; // '.'
      }
    }
    return g;
  }

  function applyMapSnapshot(map) {
    const resized = map.width !== S.width || map.height !== S.height;
    S.width = map.width;
    S.height = map.height;
    S.known = parseRows(map.known || [], false);
    S.truth = map.truth ? parseRows(map.truth, true) : null;
    S.mapVersion = map.version;
    if (resized) layout();
    else buildMapLayer();
  }

  const showTruth = () => !!S.truth && el.optTruth.checked;
  /** A true obstacle the fleet has not seen yet (drawn hatched with "show truth"). */
  const isHidden = (i) => showTruth() && S.known[i] === 2 && S.truth[i] === 1;

  function cellRGB(i) {
    const k = S.known[i];
    if (k === 1) return RGB.blocked;
    if (k === 0) return RGB.free;
    return isHidden(i) && view.cell < 4 ? RGB.hiddenSmall : RGB.unknown;
  }
  const css = (rgb) => 'rgb(' + rgb[0] + ',' + rgb[1] + ',' + rgb[2] + ')';

  /** A cell-sized tile: the unseen shade with diagonal hatching (integer cells only). */
  function makeHatch(s) {
    if (s < 4) return null;
    const t = document.createElement('canvas');
    t.width = t.height = s;
    const g = t.getContext('2d');
    g.fillStyle = css(RGB.unknown);
    g.fillRect(0, 0, s, s);
    g.strokeStyle = HATCH;
    g.lineWidth = Math.max(1, s * 0.1);
    g.beginPath();
    for (let k = -1; k <= 1; k += 0.5) {
      g.moveTo(k * s, s);
      g.lineTo(k * s + s, 0);
    }
    g.stroke();
    return layer.getContext('2d').createPattern(t, 'repeat');
  }

  /** Draws the whole map layer (on a snapshot, a resize or the truth toggle). */
  function buildMapLayer() {
    if (!S.known) return;
    const W = S.width, H = S.height, s = view.cell;
    tiny.width = W;
    tiny.height = H;
    const t = tiny.getContext('2d');
    const img = t.createImageData(W, H);
    for (let i = 0; i < W * H; i++) {
      const rgb = cellRGB(i);
      img.data[4 * i] = rgb[0];
      img.data[4 * i + 1] = rgb[1];
      img.data[4 * i + 2] = rgb[2];
      img.data[4 * i + 3] = 255;
    }
    t.putImageData(img, 0, 0);
    const g = layer.getContext('2d');
    g.imageSmoothingEnabled = false;
    g.clearRect(0, 0, layer.width, layer.height);
    g.drawImage(tiny, 0, 0, layer.width, layer.height);
    if (hatchPattern && showTruth()) {
      g.fillStyle = hatchPattern;
      for (let i = 0; i < W * H; i++) {
        if (isHidden(i)) g.fillRect((i % W) * s, ((i / W) | 0) * s, s, s);
      }
    }
    if (s >= 6) {
      g.fillStyle = GRID;
      for (let c = 0; c < W; c++) g.fillRect(c * s, 0, 1, layer.height);
      for (let r = 0; r < H; r++) g.fillRect(0, r * s, layer.width, 1);
    }
    requestDraw();
  }

  /** Redraws one cell of the layer after a delta (integer cell sizes). */
  function drawCell(i) {
    const W = S.width, s = view.cell, c = i % W, r = (i / W) | 0;
    const t = tiny.getContext('2d');
    t.fillStyle = css(cellRGB(i));
    t.fillRect(c, r, 1, 1);
    if (s < 3) return; // fractional cells: the caller rescales the whole layer
    const g = layer.getContext('2d');
    g.fillStyle = hatchPattern && isHidden(i) ? hatchPattern : css(cellRGB(i));
    g.fillRect(c * s, r * s, s, s);
    if (s >= 6) {
      g.fillStyle = GRID;
      g.fillRect(c * s, r * s, s, 1);
      g.fillRect(c * s, r * s, 1, s);
    }
  }

  /** Applies `map_delta` (or REST deltas): only the part after our version; a gap syncs. */
  function applyDeltas(d) {
    if (!S.known || d.version <= S.mapVersion) return;
    if (d.since > S.mapVersion) { syncMap(); return; }
    const all = d.deltas || [];
    // The version counts deltas, so the ones we hold already lead the list.
    const fresh = all.length === d.version - d.since ? all.slice(S.mapVersion - d.since) : all;
    for (const u of fresh) {
      if (u.row >= S.height || u.col >= S.width) continue;
      const i = u.row * S.width + u.col;
      S.known[i] = u.blocked ? 1 : 0;
      drawCell(i);
    }
    if (view.cell < 3) {
      const g = layer.getContext('2d');
      g.imageSmoothingEnabled = false;
      g.drawImage(tiny, 0, 0, layer.width, layer.height);
    }
    S.mapVersion = d.version;
    updateStats();
    requestDraw();
  }

  /** Fetches the map changes after our version over REST (after a replay or a gap). */
  async function syncMap() {
    if (conn.mapSyncing) { conn.mapSyncAgain = true; return; }
    conn.mapSyncing = true;
    try {
      const v = await api(sessionPath('/map?since=' + S.mapVersion));
      if (v && v.kind === 'deltas') applyDeltas(v);
      else if (v && v.kind === 'snapshot') applyMapSnapshot(v);
    } catch (e) {
      if (e.status === 404) sessionGone('Session not found: it was deleted.');
      else requestResync();
    } finally {
      conn.mapSyncing = false;
    }
    if (conn.mapSyncAgain) { conn.mapSyncAgain = false; syncMap(); }
  }

  /** `local` knowledge has no shared-map deltas: refetch the map, at most once a second. */
  let localMapAt = 0;
  async function refreshLocalMap() {
    if (Date.now() - localMapAt < 1000) return;
    localMapAt = Date.now();
    try {
      const v = await api(sessionPath('/map'));
      if (v && v.kind === 'snapshot') applyMapSnapshot(v);
    } catch (_) { /* the next step tries again */ }
  }

  // ---------------------------------------------------------------- drawing

  /** Sizes the canvas to fit the stage (device pixels; whole pixels per cell when possible). */
  function layout() {
    if (!S.width || !S.height) return;
    const rect = el.stage.getBoundingClientRect();
    const pad = 16;
    const dpr = window.devicePixelRatio || 1;
    const fit = Math.min((rect.width - 2 * pad) / S.width, (rect.height - 2 * pad) / S.height);
    let cell = Math.max(0.25, fit) * dpr;
    if (cell >= 3) cell = Math.floor(cell);
    view.cell = cell;
    view.dpr = dpr;
    const w = Math.max(1, Math.round(cell * S.width));
    const h = Math.max(1, Math.round(cell * S.height));
    el.canvas.width = layer.width = w;
    el.canvas.height = layer.height = h;
    el.canvas.style.width = w / dpr + 'px';
    el.canvas.style.height = h / dpr + 'px';
    hatchPattern = Number.isInteger(cell) ? makeHatch(cell) : null;
    buildMapLayer();
  }

  let drawQueued = false;
  function requestDraw() {
    if (drawQueued) return;
    drawQueued = true;
    requestAnimationFrame(draw);
  }

  function draw() {
    drawQueued = false;
    const ctx = el.canvas.getContext('2d');
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, el.canvas.width, el.canvas.height);
    if (!S.known) return;
    ctx.drawImage(layer, 0, 0);
    const s = view.cell;
    ctx.lineJoin = 'round';
    ctx.lineCap = 'round';
    const moving = S.agents.filter((a) => a.active && !a.arrived);
    if (el.optPaths.checked) for (const a of moving) drawPath(ctx, a, s, false);
    if (el.optGoals.checked) for (const a of S.agents) if (!a.arrived) drawGoal(ctx, a, s, false);
    // Arrived agents first, so that moving ones stay on top.
    for (const a of S.agents) if (!a.active || a.arrived) drawAgent(ctx, a, s);
    for (const a of moving) drawAgent(ctx, a, s);
    for (const id of S.shielded) {
      const a = S.byId.get(id);
      if (a) drawShield(ctx, a, s);
    }
    const h = S.hover && S.byId.get(S.hover);
    if (h) drawHover(ctx, h, s);
  }

  const cx = (p, s) => (p.col + 0.5) * s;
  const cy = (p, s) => (p.row + 0.5) * s;

  function drawPath(ctx, a, s, strong) {
    if (!a.path || !a.path.length) return;
    const c = colorOf(a.id);
    ctx.strokeStyle = strong ? c.solid : c.faint;
    ctx.lineWidth = Math.max(1, s * (strong ? 0.2 : 0.1));
    ctx.beginPath();
    ctx.moveTo(cx(a.position, s), cy(a.position, s));
    for (const p of a.path) ctx.lineTo(cx(p, s), cy(p, s));
    ctx.stroke();
  }

  function drawGoal(ctx, a, s, strong) {
    const lw = Math.max(1, s * (strong ? 0.2 : 0.13));
    ctx.strokeStyle = colorOf(a.id).solid;
    ctx.lineWidth = lw;
    const inset = Math.max(lw / 2, s * 0.2);
    ctx.strokeRect(a.goal.col * s + inset, a.goal.row * s + inset, s - 2 * inset, s - 2 * inset);
  }

  /** D* Lite: filled circle; policy: diamond; a corner badge for crowded / loop / no_path. */
  function drawAgent(ctx, a, s) {
    const x = cx(a.position, s), y = cy(a.position, s);
    const rad = Math.max(1, s * 0.38);
    const done = a.arrived || !a.active;
    ctx.fillStyle = done ? ARRIVED_COLOR : colorOf(a.id).solid;
    ctx.beginPath();
    if (!done && a.mode === 'policy') {
      const d = rad * 1.18;
      ctx.moveTo(x, y - d);
      ctx.lineTo(x + d, y);
      ctx.lineTo(x, y + d);
      ctx.lineTo(x - d, y);
      ctx.closePath();
    } else {
      ctx.arc(x, y, rad, 0, Math.PI * 2);
    }
    ctx.fill();
    if (s >= 5) {
      ctx.strokeStyle = 'rgba(0, 0, 0, 0.6)';
      ctx.lineWidth = Math.max(1, s * 0.06);
      ctx.stroke();
    }
    if (done && s >= 6) {
      ctx.strokeStyle = '#ffffff';
      ctx.lineWidth = Math.max(1.2, s * 0.1);
      ctx.beginPath();
      ctx.moveTo(x - rad * 0.5, y);
      ctx.lineTo(x - rad * 0.1, y + rad * 0.4);
      ctx.lineTo(x + rad * 0.55, y - rad * 0.4);
      ctx.stroke();
    }
    if (a.heading && s >= 6) drawHeading(ctx, x, y, rad, a.heading);
    const badge = !done && REASON_COLOR[a.reason];
    if (badge) {
      const b = Math.max(2, Math.round(s * 0.34));
      const bx = (a.position.col + 1) * s - b, by = a.position.row * s;
      ctx.fillStyle = badge;
      ctx.fillRect(bx, by, b, b);
      if (s >= 6) {
        ctx.strokeStyle = '#000000';
        ctx.lineWidth = 1;
        ctx.strokeRect(bx + 0.5, by + 0.5, b - 1, b - 1);
      }
    }
  }

  /** Robots that turn (`motion: rotate`): a white notch on the side the robot faces. */
  function drawHeading(ctx, x, y, rad, heading) {
    const [dx, dy] = { N: [0, -1], E: [1, 0], S: [0, 1], W: [-1, 0] }[heading] || [0, 0];
    ctx.strokeStyle = '#ffffff';
    ctx.lineWidth = Math.max(1.2, rad * 0.3);
    ctx.beginPath();
    ctx.moveTo(x + dx * rad * 0.2, y + dy * rad * 0.2);
    ctx.lineTo(x + dx * rad * 0.95, y + dy * rad * 0.95);
    ctx.stroke();
  }

  function drawShield(ctx, a, s) {
    const x = cx(a.position, s), y = cy(a.position, s);
    const rad = Math.max(2, s * 0.58);
    ctx.beginPath();
    ctx.arc(x, y, rad, 0, Math.PI * 2);
    ctx.strokeStyle = 'rgba(0, 0, 0, 0.7)';
    ctx.lineWidth = Math.max(2, s * 0.2);
    ctx.stroke();
    ctx.strokeStyle = SHIELD_COLOR;
    ctx.lineWidth = Math.max(1.2, s * 0.12);
    ctx.stroke();
  }

  function drawHover(ctx, a, s) {
    drawPath(ctx, a, s, true);
    if (!a.arrived) drawGoal(ctx, a, s, true);
    ctx.beginPath();
    ctx.arc(cx(a.position, s), cy(a.position, s), Math.max(3, s * 0.7), 0, Math.PI * 2);
    ctx.strokeStyle = '#ffffff';
    ctx.lineWidth = Math.max(1.5, s * 0.12);
    ctx.stroke();
  }

  // ---------------------------------------------------------------- hover tooltip

  function onMouseMove(e) {
    const rect = el.canvas.getBoundingClientRect();
    if (!rect.width || !S.known) return;
    const x = (e.clientX - rect.left) * (el.canvas.width / rect.width);
    const y = (e.clientY - rect.top) * (el.canvas.height / rect.height);
    S.mouse = { row: Math.floor(y / view.cell), col: Math.floor(x / view.cell), x: e.clientX, y: e.clientY };
    updateHover();
  }

  function onMouseLeave() {
    S.mouse = null;
    updateHover();
  }

  /** Finds the agent (or the goal) under the mouse; shows its tooltip. */
  function updateHover() {
    let a = null, goal = false;
    if (S.mouse) {
      const k = key(S.mouse);
      a = S.agentAt.get(k) || null;
      if (!a) { a = S.goalAt.get(k) || null; goal = !!a; }
    }
    const id = a ? a.id : null;
    if (id !== S.hover) { S.hover = id; requestDraw(); }
    if (!a) { el.tooltip.hidden = true; return; }
    const act = S.lastAction.get(a.id);
    const mode = a.mode === 'planner' ? 'D* Lite' : a.mode === 'policy' ? 'policy'
      : a.mode === 'fallback' ? 'fallback (stalled group, LaCAM)' : '–';
    const state = a.arrived ? 'arrived' : a.active ? 'moving' : 'inactive';
    const lines = [
      'position  row ' + a.position.row + ', col ' + a.position.col,
      'goal      row ' + a.goal.row + ', col ' + a.goal.col,
      'mode      ' + mode,
      'reason    ' + (a.reason ? a.reason.replace('_', ' ') : '–'),
      'state     ' + state,
    ];
    if (act) lines.push('action    ' + act.action_name + (act.shielded ? ' (shielded)' : ''));
    if (a.path && a.path.length) lines.push('path      ' + a.path.length + ' cells');
    const b = document.createElement('b');
    b.textContent = a.id + (goal ? ' (its goal)' : '');
    b.style.color = colorOf(a.id).solid;
    el.tooltip.replaceChildren(b, document.createTextNode('\n' + lines.join('\n')));
    el.tooltip.hidden = false;
    const st = el.stage.getBoundingClientRect();
    const tw = el.tooltip.offsetWidth, th = el.tooltip.offsetHeight;
    let left = S.mouse.x - st.left + 14, top = S.mouse.y - st.top + 14;
    if (left + tw > st.width - 4) left = S.mouse.x - st.left - tw - 14;
    if (top + th > st.height - 4) top = S.mouse.y - st.top - th - 14;
    el.tooltip.style.left = Math.max(4, left) + 'px';
    el.tooltip.style.top = Math.max(4, top) + 'px';
  }

  // ---------------------------------------------------------------- WebSocket

  function send(msg) {
    if (!conn.ws || conn.ws.readyState !== 1) {
      showMessage('Not connected: the command was not sent.');
      return false;
    }
    conn.ws.send(JSON.stringify(msg));
    return true;
  }

  function requestResync() {
    if (conn.resyncPending || !conn.ws || conn.ws.readyState !== 1) return;
    conn.resyncPending = true;
    conn.ws.send(JSON.stringify({ type: 'resync' }));
  }

  function clearTimers() {
    clearTimeout(conn.timer);
    clearInterval(conn.countdown);
    conn.timer = conn.countdown = null;
  }

  function stopPing() {
    clearInterval(conn.pingTimer);
    conn.pingTimer = null;
  }

  /** Application pings; a socket silent for SILENT_MS is dropped and reconnected. */
  function startPing() {
    stopPing();
    conn.pingTimer = setInterval(() => {
      if (!conn.ws) return;
      if (Date.now() - conn.lastHeard > SILENT_MS) { dropSocket(); return; }
      if (conn.ws.readyState === 1) conn.ws.send(JSON.stringify({ type: 'ping', nonce: ++conn.nonce }));
    }, PING_MS);
  }

  function dropSocket() {
    const ws = conn.ws;
    conn.ws = null;
    stopPing();
    if (ws) {
      ws.onclose = ws.onmessage = ws.onerror = null;
      try { ws.close(); } catch (_) { /* already closed */ }
    }
    if (!conn.closedForGood) scheduleReconnect();
  }

  /** Checks over REST that the session exists: 'ok', 'gone', 'auth' or 'down'. */
  async function probe() {
    try {
      const st = await api(sessionPath());
      if (!S.session && st && st.session) { S.session = st.session; renderInfo(); }
      return 'ok';
    } catch (e) {
      if (e.status === 404 || e.status === 400 || e.status === 422) return 'gone';
      if (e.status === 401 || e.status === 403) {
        showMessage(e.message || 'A valid token is required (?token=...).');
        return 'auth';
      }
      return 'down';
    }
  }

  async function attempt() {
    const p = await probe();
    if (conn.closedForGood) return;
    if (p === 'gone') { sessionGone(conn.everConnected ? 'The session is gone (deleted).' : 'Session not found.'); return; }
    if (p === 'auth') { conn.closedForGood = true; setStatus('error'); showBanner('Not authorized: open the page with ?token=...', true); return; }
    if (p === 'down') { scheduleReconnect(); return; }
    openSocket();
  }

  function openSocket() {
    const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
    let url = proto + '//' + location.host + sessionPath('/ws');
    if (token) url += '?token=' + encodeURIComponent(token);
    let ws;
    try { ws = new WebSocket(url); } catch (_) { scheduleReconnect(); return; }
    conn.ws = ws;
    conn.lastHeard = Date.now();
    if (el.status.dataset.status !== 'reconnecting') setStatus('connecting');
    ws.onmessage = (ev) => {
      if (ws !== conn.ws) return;
      conn.lastHeard = Date.now();
      let msg;
      try { msg = JSON.parse(ev.data); } catch (_) { return; }
      try { handle(msg); } catch (e) { console.error('chs viewer: bad message', msg, e); }
    };
    ws.onclose = () => {
      if (ws !== conn.ws) return;
      conn.ws = null;
      stopPing();
      if (!conn.closedForGood) scheduleReconnect();
    };
    ws.onerror = () => { /* onclose follows */ };
  }

  /** Backoff 1s, 2s, 4s, 8s, then every 10s, with a countdown banner. */
  function scheduleReconnect() {
    clearTimers();
    let left = BACKOFF_S[Math.min(conn.attempt, BACKOFF_S.length - 1)];
    conn.attempt++;
    setStatus('reconnecting');
    const what = conn.everConnected ? 'Connection lost' : 'Cannot reach the session';
    const show = () => showBanner(what + ', reconnecting in ' + left + 's...');
    show();
    conn.countdown = setInterval(() => { left = Math.max(1, left - 1); show(); }, 1000);
    conn.timer = setTimeout(() => {
      clearTimers();
      showBanner('Reconnecting...');
      attempt();
    }, left * 1000);
  }

  function sessionGone(text) {
    conn.closedForGood = true;
    clearTimers();
    const ws = conn.ws;
    conn.ws = null;
    stopPing();
    if (ws) { ws.onclose = null; try { ws.close(); } catch (_) { /* closed */ } }
    S.running = false;
    setStatus('closed');
    showBanner(text, true);
    if (!S.known) showPlaceholder(text + ' Pick another session or create one.');
  }

  // ---------------------------------------------------------------- server messages

  function handle(m) {
    switch (m.type) {
      case 'hello': return onHello(m);
      case 'snapshot': return onSnapshot(m);
      case 'step_result': return onStepResult(m);
      case 'map_delta': return applyDeltas(m);
      case 'arrival': return log(m.agent + ' arrived', m.step);
      case 'mode_switch': return; // the next step_result carries every agent's mode
      case 'fleet_changed':
        setAgents(m.agents);
        log('fleet changed: ' + S.agents.length + ' agents');
        updateStats();
        updateHover();
        return requestDraw();
      case 'clock_changed':
        S.running = !!m.running;
        if (m.interval_ms) S.interval = m.interval_ms;
        log(S.running ? 'clock running, ' + S.interval + ' ms' : 'clock paused');
        return updateControls();
      case 'lagged':
        log('viewer lagged: ' + m.missed + ' events missed, resyncing');
        return requestResync();
      case 'error': {
        const p = m.problem || {};
        showMessage(describeProblem(p) || 'The server refused the command.');
        return log('error: ' + (p.detail || p.title || ''));
      }
      case 'pong': return;
      case 'session_closed': return sessionGone('The session was deleted.');
      default: return;
    }
  }

  function onHello(m) {
    conn.attempt = 0;
    conn.everConnected = true;
    clearTimers();
    hideBanner();
    const s = m.session;
    const reconnect = S.haveSnapshot;
    S.session = s;
    S.running = s.running;
    S.done = s.done;
    if (reconnect && s.agents === S.agents.length) {
      // Replays the steps we missed; the map changes they made come over REST.
      conn.ws.send(JSON.stringify({ type: 'subscribe', since_seq: S.seq }));
      if (s.map_version > S.mapVersion) syncMap();
      log('reconnected');
    } else {
      conn.ws.send(JSON.stringify({ type: 'subscribe' }));
    }
    startPing();
    setStatus('live');
    renderInfo();
  }

  function onSnapshot(m) {
    const st = m.state;
    conn.resyncPending = false;
    S.session = st.session;
    S.config = st.config;
    S.step = st.session.step;
    S.seq = st.session.seq;
    S.done = st.session.done;
    S.running = st.session.running;
    if (!S.haveSnapshot && st.config && st.config.step_interval_ms) S.interval = st.config.step_interval_ms;
    setAgents(st.agents);
    countsFromAgents();
    S.shielded = new Set();
    S.lastAction = new Map();
    showPlaceholder('');
    applyMapSnapshot(m.map);
    S.haveSnapshot = true;
    loadShieldBase();
    renderInfo();
    updateControls();
    updateStats();
    updateHover();
    requestDraw();
  }

  function onStepResult(m) {
    const r = m.result;
    if (!S.haveSnapshot) return;
    if (r.seq <= S.seq) return; // seen already (a replay overlapping the live stream)
    S.step = r.step;
    S.seq = r.seq;
    S.done = r.done;
    if (Array.isArray(m.agents) && m.agents.length) setAgents(m.agents);
    countsFromActions(r.actions);
    recordShield(r.step, S.shielded.size);
    if (r.map_version > S.mapVersion) syncMap(); // its map_delta was missed (replay)
    else if (S.config && S.config.knowledge === 'local') refreshLocalMap();
    updateStats();
    updateControls();
    updateHover();
    requestDraw();
  }

  // ---------------------------------------------------------------- UI

  function onPlay() { send({ type: 'clock', running: true, interval_ms: Number(el.speed.value) }); }
  function onPause() { send({ type: 'clock', running: false }); }
  function onTick() { send({ type: 'tick' }); }
  function onSpeed() {
    const ms = Number(el.speed.value);
    S.interval = ms;
    send({ type: 'clock', running: S.running, interval_ms: ms });
  }

  function intField(input, name, min, max) {
    const v = Number(input.value);
    if (!Number.isInteger(v) || v < min || v > max) throw new Error(name + ' must be a whole number in ' + min + '..' + max);
    return v;
  }

  async function onCreate(ev) {
    ev.preventDefault();
    el.formError.hidden = true;
    let body;
    try {
      const generator = el.fGenerator.value;
      const width = intField(el.fWidth, 'width', 2, 4096);
      const height = intField(el.fHeight, 'height', 2, 4096);
      const count = intField(el.fAgents, 'agents', 1, 100000);
      const seed = intField(el.fSeed, 'seed', 0, Number.MAX_SAFE_INTEGER);
      const density = Number(el.fDensity.value);
      if (generator === 'random' && !(density >= 0 && density <= 0.9)) throw new Error('density must be in 0..0.9');
      body = {
        world: 'simulated',
        map: { kind: 'generate', generator, width, height, density: generator === 'random' ? density : 0, seed },
        random_agents: { count, seed },
        config: {},
      };
      const name = el.fName.value.trim();
      if (name) body.name = name;
      if (el.fRun.checked) body.config.step_interval_ms = Number(el.speed.value) || 200;
    } catch (e) {
      el.formError.textContent = e.message;
      el.formError.hidden = false;
      return;
    }
    el.fSubmit.disabled = true;
    try {
      const st = await api('/v1/sessions', { method: 'POST', body });
      location.assign(pageUrl(st.session.id));
    } catch (e) {
      el.formError.textContent = 'Could not create the session: ' + e.message;
      el.formError.hidden = false;
      el.fSubmit.disabled = false;
    }
  }

  function onKey(e) {
    const tag = e.target && e.target.tagName;
    if (tag === 'INPUT' || tag === 'SELECT' || tag === 'TEXTAREA' || tag === 'BUTTON' || e.ctrlKey || e.metaKey || e.altKey) return;
    if (!isSimulated() || !isLive()) return;
    if (e.key === ' ') {
      e.preventDefault();
      if (S.running) onPause(); else if (!S.done) onPlay();
    } else if ((e.key === 's' || e.key === 'ArrowRight') && !S.done) {
      onTick();
    }
  }

  function bindUi() {
    el.select.addEventListener('change', () => {
      const id = el.select.value;
      if (id && id !== sessionId) location.assign(pageUrl(id));
    });
    el.refresh.addEventListener('click', refreshPicker);
    el.play.addEventListener('click', onPlay);
    el.pause.addEventListener('click', onPause);
    el.tick.addEventListener('click', onTick);
    el.speed.addEventListener('change', onSpeed);
    el.optTruth.addEventListener('change', buildMapLayer);
    el.optPaths.addEventListener('change', requestDraw);
    el.optGoals.addEventListener('change', requestDraw);
    const density = () => { el.fDensityRow.hidden = el.fGenerator.value !== 'random'; };
    el.fGenerator.addEventListener('change', density);
    density();
    el.form.addEventListener('submit', onCreate);
    el.canvas.addEventListener('mousemove', onMouseMove);
    el.canvas.addEventListener('mouseleave', onMouseLeave);
    document.addEventListener('keydown', onKey);
    let pending = false;
    const relayout = () => {
      if (pending) return;
      pending = true;
      requestAnimationFrame(() => { pending = false; layout(); });
    };
    if (window.ResizeObserver) new ResizeObserver(relayout).observe(el.stage);
    window.addEventListener('resize', relayout);
  }

  async function boot() {
    bindUi();
    updateStats();
    updateControls();
    let sessions = null;
    try {
      sessions = await loadSessions();
      fillPicker(sessions);
    } catch (e) {
      fillPicker([]);
      if (e.status === 401 || e.status === 403) {
        setStatus('error');
        showBanner('Not authorized: open the page with ?token=...', true);
        showMessage(e.message);
        return;
      }
      showMessage('Could not list sessions: ' + e.message);
    }
    if (!sessionId) {
      if (sessions && sessions.length) {
        // `/`: open the most recent session.
        const newest = sessions.reduce((a, b) => (b.created_at >= a.created_at ? b : a));
        sessionId = newest.id;
        history.replaceState(null, '', pageUrl(sessionId));
        el.select.value = sessionId;
      } else {
        setStatus('idle');
        el.newDetails.open = true;
        showPlaceholder('No sessions yet: create a demo session in the panel.');
        return;
      }
    }
    setStatus('connecting');
    attempt();
  }

  boot();
})();
