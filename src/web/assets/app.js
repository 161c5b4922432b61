// The operator's page: the state over the WebSocket (ws, relative to the page), commands to
// api/command, the tables from api/params and api/logs. Every URL is relative to the page.
import { View3d } from './view3d.js';
import { Plots } from './plots.js';

const $ = (id) => document.getElementById(id);
let model = null;
let view = null;
let last = null;
let feedSeq = -1;
const plots = new Plots($('plot-force'), $('plot-tool'), $('plot-currents'));

function fmt(v, d = 3) {
  return v === null || v === undefined ? '–' : Number(v).toFixed(d);
}

function setState(s) {
  last = s;
  const st = $('state');
  st.textContent = s.state;
  st.className = 'state-' + s.state;
  $('mode').textContent = s.mode;
  $('law').textContent = s.law ?? '–';
  $('force-source').textContent = s.force.source ?? '–';
  $('bus').textContent = s.link.bus;
  $('cycle').textContent = `${fmt(s.link.cycle_rate_hz, 0)} Hz, ${s.link.deadline_misses} missed`;
  $('faults').innerHTML = s.faults.map((f) => `<div><b>${f.name}</b>: ${f.meaning}</div>`).join('');
  joints(s);
  if (view) view.pose(s);
  plots.push(s);
  if (s.feed_seq !== feedSeq) {
    feedSeq = s.feed_seq;
    events();
  }
}

function joints(s) {
  const body = $('joints').tBodies[0];
  const n = s.joints.position.length;
  while (body.rows.length < n) body.insertRow().innerHTML = '<td></td>'.repeat(6);
  for (let k = 0; k < n; k++) {
    const row = body.rows[k];
    const mj = model && model.joints[k];
    const lim = mj && mj.limits;
    const q = s.joints.position[k];
    let cls = '';
    let range = '–';
    if (lim && lim.min !== null && lim.max !== null && q !== null) {
      const span = lim.max - lim.min;
      const margin = Math.min(q - lim.min, lim.max - q);
      cls = margin <= 0.01 * span ? 'at' : margin < 0.1 * span ? 'near' : '';
      range = `${fmt(lim.min, 2)} … ${fmt(lim.max, 2)}`;
    }
    row.className = cls;
    const cells = [mj ? mj.name : k + 1, fmt(q), fmt(s.joints.velocity[k]),
      fmt(s.joints.current_a[k]), fmt(s.joints.torque_nm[k], 2), range];
    cells.forEach((c, i) => { row.cells[i].textContent = c; });
  }
}

async function events() {
  try {
    const r = await fetch('api/events');
    const { events } = await r.json();
    $('events').innerHTML = events.slice(-20).reverse().map((e) => {
      const t = new Date(e.t_s * 1000).toLocaleTimeString();
      return `<li>${t} #${e.ticket % 100000} ${e.outcome} ${escape(e.text)}</li>`;
    }).join('');
  } catch (e) { /* the next state tries again */ }
}

function escape(s) {
  return s.replace(/[&<>]/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;' }[c]));
}

async function send(cmd) {
  const a = $('answer');
  a.textContent = `${cmd.command}: sending`;
  a.className = 'answer';
  try {
    const r = await fetch('api/command', {
      method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(cmd),
    });
    const j = await r.json();
    if (j.error) {
      a.textContent = `${cmd.command}: refused (${r.status}): ${j.error}`;
      a.className = 'answer bad';
    } else {
      const bad = ['refused', 'denied', 'failed'].includes(j.result);
      a.textContent = `${cmd.command}: ${j.result}${j.reason ? ': ' + j.reason : ''}`;
      a.className = 'answer ' + (bad ? 'bad' : 'good');
    }
  } catch (e) {
    a.textContent = `${cmd.command}: no answer (${e})`;
    a.className = 'answer bad';
  }
}

function numbers(text) {
  return text.split(',').map((v) => (v.trim() === '' ? null : Number(v)));
}

function wire() {
  document.querySelectorAll('button[data-cmd]').forEach((b) => {
    b.addEventListener('click', () => send(JSON.parse(b.dataset.cmd)));
  });
  $('btn-law').onclick = () => send({ command: 'select_law', law: $('law-select').value });
  $('btn-contact').onclick = () => send({
    command: 'contact', force_n: Number($('contact-force').value),
    direction: numbers($('contact-dir').value), approach_speed_m_s: 0.02, max_travel_m: 0.2,
  });
  $('btn-joints').onclick = () => send({ command: 'move_joints', positions: numbers($('joints-target').value) });
  $('btn-tool').onclick = () => send({
    command: 'move_tool', frame: $('tool-frame').value, position_m: numbers($('tool-target').value),
  });
  document.querySelectorAll('button.jog').forEach((b) => {
    b.addEventListener('click', () => {
      if (!last) return;
      const p = last.tool.position_base_m.slice();
      p[Number(b.dataset.axis)] += Number(b.dataset.sign) * Number($('jog-step').value) / 1000;
      send({ command: 'move_tool', frame: 'base', position_m: p, duration_s: 1.0 });
    });
  });
}

function connect() {
  const url = new URL('ws', location.href);
  url.protocol = location.protocol === 'https:' ? 'wss:' : 'ws:';
  const ws = new WebSocket(url);
  ws.onopen = () => { $('conn').textContent = 'live'; };
  ws.onmessage = (m) => setState(JSON.parse(m.data));
  ws.onclose = () => {
    $('conn').textContent = 'reconnecting';
    setTimeout(connect, 1000);
  };
}

async function tables() {
  const p = await (await fetch('api/params')).json();
  $('params').tBodies[0].innerHTML = p.params.map((r) => `<tr><td>${r.id}</td><td>${r.value}</td>`
    + `<td>${r.unit}</td><td>${r.min}</td><td>${r.max}</td><td>${r.default}</td>`
    + `<td>${escape(r.description)}</td></tr>`).join('');
  const l = await (await fetch('api/logs')).json();
  $('logs').innerHTML = l.files.length === 0 ? '<li>none</li>' : l.files.map((f) =>
    `<li><a href="api/logs/${encodeURIComponent(f.name)}">${escape(f.name)}</a> ${f.bytes} bytes</li>`).join('');
}

async function start() {
  wire();
  try {
    model = await (await fetch('api/model')).json();
    view = new View3d($('view3d'), model);
  } catch (e) {
    $('view3d-note').textContent = `3D view unavailable: ${e.message || e}`;
  }
  try {
    setState(await (await fetch('api/state')).json());
  } catch (e) { /* the WebSocket brings it */ }
  connect();
  tables();
  setInterval(tables, 10000);
}

start();
