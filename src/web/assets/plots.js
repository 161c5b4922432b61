// Rolling plots of the last 30 s from the pushed state (uPlot, the global of its IIFE build):
// the contact force (setpoint, estimate, the guard's), the tool's position (base frame) and
// the joints' currents. Redrawn 5 times a second.
const SPAN_S = 30;
const REDRAW_MS = 200;
const COLORS = ['#ff6060', '#60d060', '#6090ff', '#e0d040', '#d060e0', '#40d0d0', '#ffa040', '#a0a0a0'];

function chart(el, title, unit, names) {
  const series = [{}].concat(names.map((n, i) => ({ label: n, stroke: COLORS[i % COLORS.length], width: 1.5 })));
  const opts = {
    title, width: 420, height: 200, series,
    scales: { x: { time: false } },
    axes: [{ stroke: '#9fb3c8', label: 's' }, { stroke: '#9fb3c8', label: unit }],
  };
  const data = [[]].concat(names.map(() => []));
  return { plot: new uPlot(opts, data, el), data };
}

export class Plots {
  constructor(force, tool, currents) {
    this.els = { force, tool, currents };
    this.force = chart(force, 'contact force', 'N', ['setpoint', 'estimate |F|', 'guard |F|']);
    this.tool = chart(tool, 'tool position (base)', 'm', ['x', 'y', 'z']);
    this.currents = null;
    this.lastDraw = 0;
  }

  push(s) {
    const t = s.joints.t_s;
    const g = s.force.guard_force_n;
    const guard = g.every((v) => v !== null) ? Math.hypot(...g) : null;
    this.add(this.force, t, [s.force.setpoint_n, s.force.magnitude_n, guard]);
    this.add(this.tool, t, s.tool.position_base_m);
    if (!this.currents && s.joints.current_a.length > 0) {
      const names = s.joints.current_a.map((_, k) => `joint ${k + 1}`);
      this.currents = chart(this.els.currents, 'joint currents', 'A', names);
    }
    if (this.currents) this.add(this.currents, t, s.joints.current_a);
    const now = performance.now();
    if (now - this.lastDraw > REDRAW_MS) {
      this.lastDraw = now;
      for (const c of [this.force, this.tool, this.currents]) if (c) c.plot.setData(c.data);
    }
  }

  add(c, t, values) {
    const x = c.data[0];
    if (x.length > 0 && t <= x[x.length - 1]) return;
    x.push(t);
    values.forEach((v, i) => c.data[i + 1] && c.data[i + 1].push(v));
    while (x.length > 0 && x[0] < t - SPAN_S) c.data.forEach((a) => a.shift());
  }
}
