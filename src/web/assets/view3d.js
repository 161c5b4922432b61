// The arm in 3D from api/model: each joint's frame at its origin in the parent's body frame,
// turned (or slid) by its angle about z; each body drawn as the cylinder the hydrodynamic
// model uses; the tool frame; the contact force as an arrow (base frame, 1 cm per N).
import * as THREE from './vendor/three.module.min.js';

const Z = new THREE.Vector3(0, 0, 1);
const Y = new THREE.Vector3(0, 1, 0);
const NEAR = new THREE.Color(0xffa030);
const AT = new THREE.Color(0xff3030);
const OK = new THREE.Color(0x7fa7c9);

function place(obj, pose) {
  const [x, y, z] = pose.xyz_m;
  const [w, qx, qy, qz] = pose.q_wxyz;
  obj.position.set(x, y, z);
  obj.quaternion.set(qx, qy, qz, w);
}

export class View3d {
  constructor(el, model) {
    this.model = model;
    this.renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    el.appendChild(this.renderer.domElement);
    this.el = el;
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0x0a0f14);
    this.scene.add(new THREE.AmbientLight(0xffffff, 0.6));
    const sun = new THREE.DirectionalLight(0xffffff, 1.2);
    sun.position.set(1, 2, 1.5);
    this.scene.add(sun);
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.01, 20);
    this.orbit = { az: 0.8, el: 0.4, r: 1.6 };
    // the base frame (z up in the model) drawn with three's y up
    this.root = new THREE.Group();
    this.root.rotation.x = -Math.PI / 2;
    this.scene.add(this.root);
    this.root.add(new THREE.AxesHelper(0.15));
    this.scene.add(new THREE.GridHelper(2, 20, 0x304050, 0x1c2834));
    this.build();
    this.mouse();
    new ResizeObserver(() => this.resize()).observe(el);
    this.resize();
  }

  build() {
    this.frames = [];
    this.bodies = [];
    this.materials = [];
    for (const j of this.model.joints) {
      const frame = new THREE.Group();
      place(frame, j.origin);
      const body = new THREE.Group();
      frame.add(body);
      const parent = j.parent === null ? this.root : this.bodies[j.parent];
      parent.add(frame);
      frame.add(new THREE.AxesHelper(0.05));
      const mat = new THREE.MeshStandardMaterial({ color: OK.clone(), metalness: 0.3, roughness: 0.6 });
      for (const c of j.cylinders) {
        const g = new THREE.CylinderGeometry(c.radius_m, c.radius_m, c.length_m, 24);
        const m = new THREE.Mesh(g, mat);
        m.quaternion.setFromUnitVectors(Y, new THREE.Vector3(...c.axis).normalize());
        m.position.set(...c.center_m);
        body.add(m);
      }
      this.frames.push(frame);
      this.bodies.push(body);
      this.materials.push(mat);
    }
    this.tool = new THREE.AxesHelper(0.08);
    place(this.tool, this.model.tool.offset);
    (this.bodies[this.model.tool.parent] || this.root).add(this.tool);
    this.arrow = new THREE.ArrowHelper(Z, new THREE.Vector3(), 0.001, 0xff4040, 0.03, 0.02);
    this.arrow.visible = false;
    this.root.add(this.arrow);
  }

  /** Pose the arm from the state `s` (joint angles, tool, force). */
  pose(s) {
    const q = s.joints.position;
    this.model.joints.forEach((j, k) => {
      const v = q[k];
      if (v === null || v === undefined) return;
      const body = this.bodies[k];
      if (j.kind === 'prismatic') body.position.set(0, 0, v);
      else body.quaternion.setFromAxisAngle(Z, v);
      const lim = j.limits;
      let color = OK;
      if (lim && lim.min !== null && lim.max !== null) {
        const span = lim.max - lim.min;
        const margin = Math.min(v - lim.min, lim.max - v);
        color = margin <= 0.01 * span ? AT : margin < 0.1 * span ? NEAR : OK;
      }
      this.materials[k].color.copy(color);
    });
    const f = s.force.force_n;
    const p = s.tool.position_base_m;
    if (f.every((v) => v !== null) && p.every((v) => v !== null)) {
      const v = new THREE.Vector3(...f);
      const n = v.length();
      this.arrow.visible = n > 0.5;
      if (this.arrow.visible) {
        this.arrow.position.set(...p);
        this.arrow.setDirection(v.normalize());
        this.arrow.setLength(Math.max(0.05, 0.01 * n), 0.03, 0.02);
      }
    } else {
      this.arrow.visible = false;
    }
    this.render();
  }

  mouse() {
    const c = this.renderer.domElement;
    let drag = null;
    c.addEventListener('pointerdown', (e) => { drag = [e.clientX, e.clientY]; });
    window.addEventListener('pointerup', () => { drag = null; });
    c.addEventListener('pointermove', (e) => {
      if (!drag) return;
      this.orbit.az -= (e.clientX - drag[0]) * 0.01;
      this.orbit.el = Math.max(-1.4, Math.min(1.4, this.orbit.el + (e.clientY - drag[1]) * 0.01));
      drag = [e.clientX, e.clientY];
      this.render();
    });
    c.addEventListener('wheel', (e) => {
      e.preventDefault();
      this.orbit.r = Math.max(0.3, Math.min(6, this.orbit.r * (e.deltaY > 0 ? 1.1 : 0.9)));
      this.render();
    });
  }

  resize() {
    const w = this.el.clientWidth || 400;
    const h = this.el.clientHeight || 300;
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  /** Draw at the next animation frame, at most 10 times a second (drawing on the CPU, as a
   * headless browser does, must not fall behind the states). */
  render() {
    if (this.queued) return;
    this.queued = true;
    const wait = Math.max(0, 100 - (performance.now() - (this.drawn || 0)));
    setTimeout(() => requestAnimationFrame(() => {
      this.queued = false;
      this.drawn = performance.now();
      this.draw();
    }), wait);
  }

  draw() {
    const o = this.orbit;
    this.camera.position.set(o.r * Math.cos(o.el) * Math.sin(o.az), o.r * Math.sin(o.el) + 0.2,
      o.r * Math.cos(o.el) * Math.cos(o.az));
    this.camera.lookAt(0, 0.2, 0);
    this.renderer.render(this.scene, this.camera);
  }
}
