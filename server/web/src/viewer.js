// The job page's 3D view (three.js): the textured model.glb (Draco, decoder bundled under
// /console/draco/), the cloud-to-mesh heat map cmd.glb as a toggle, and the adjusted camera
// centres of sfm/images.txt coloured by platform. Everything in the glTF frame: y up,
// glTF (x, y, z) = local (x, z, -y), as worker/export writes model.glb and cmd.glb.
import * as THREE from 'three';
import {GLTFLoader} from 'three/examples/jsm/loaders/GLTFLoader.js';
import {DRACOLoader} from 'three/examples/jsm/loaders/DRACOLoader.js';
import {OrbitControls} from 'three/examples/jsm/controls/OrbitControls.js';
import {authHeaders, request} from './api.js';

export const PLATFORM_COLOURS = {aerial: '#e8590c', mms: '#1c7ed6', backpack: '#2f9e44', other: '#ae3ec9'};

// COLMAP images.txt: per image two lines, the first
// IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME; the centre is -Rᵀt (R from the quaternion).
export function cameraCentres(text) {
  const out = [];
  // Strictly pairs of lines after the comments: an image without observations has an empty
  // second line, so blank lines must not be dropped.
  const lines = text.split('\n').filter((l) => !l.startsWith('#'));
  for (let i = 0; i < lines.length; i += 2) {
    const f = lines[i].trim().split(/\s+/);
    if (f.length < 10) continue;
    const [qw, qx, qy, qz, tx, ty, tz] = f.slice(1, 8).map(Number);
    const q = new THREE.Quaternion(qx, qy, qz, qw).normalize();
    const centre = new THREE.Vector3(tx, ty, tz).applyQuaternion(q.invert()).negate();
    out.push({name: f.slice(9).join(' '), centre});
  }
  return out;
}

function localToGltf(v) {
  return new THREE.Vector3(v.x, v.z, -v.y);
}

export class JobViewer {
  constructor(canvas) {
    this.canvas = canvas;
    // preserveDrawingBuffer: screenshots and the pixel check read the canvas after rendering.
    this.renderer = new THREE.WebGLRenderer({canvas, antialias: true, preserveDrawingBuffer: true});
    this.renderer.setPixelRatio(1);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0x111418);
    this.scene.add(new THREE.AmbientLight(0xffffff, 2.5));
    this.camera = new THREE.PerspectiveCamera(50, 16 / 9, 0.1, 10000);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.listenToKeyEvents(canvas);  // arrow keys pan when the canvas has focus
    this.controls.addEventListener('change', () => this.render());
    const draco = new DRACOLoader();
    draco.setDecoderPath('/console/draco/');
    this.loader = new GLTFLoader();
    this.loader.setDRACOLoader(draco);
    this.loader.setRequestHeader(authHeaders());
    this.layers = {};
    new ResizeObserver(() => this.resize()).observe(canvas);
    this.resize();
  }

  resize() {
    const w = this.canvas.clientWidth || 960, h = this.canvas.clientHeight || 540;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  render() {
    this.renderer.render(this.scene, this.camera);
  }

  async loadGlb(name, url) {
    const gltf = await this.loader.loadAsync(url);
    this.layers[name] = gltf.scene;
    this.scene.add(gltf.scene);
    return gltf.scene;
  }

  // The textured model; frames the view on it. Resolves with {triangles, textured}.
  async loadModel(url) {
    const model = await this.loadGlb('model', url);
    let triangles = 0, textured = false;
    model.traverse((o) => {
      if (!o.isMesh) return;
      const g = o.geometry;
      triangles += (g.index ? g.index.count : g.attributes.position.count) / 3;
      if (o.material && o.material.map) textured = true;
    });
    const box = new THREE.Box3().setFromObject(model);
    const centre = box.getCenter(new THREE.Vector3());
    const size = box.getSize(new THREE.Vector3()).length() || 1;
    this.camera.near = size / 1000;
    this.camera.far = size * 20;
    this.camera.position.set(centre.x + 0.6 * size, centre.y + 0.7 * size, centre.z + 0.6 * size);
    this.camera.updateProjectionMatrix();
    this.controls.target.copy(centre);
    this.controls.update();
    this.render();
    return {triangles, textured};
  }

  async loadHeatMap(url) {
    const cloud = await this.loadGlb('heatmap', url);
    cloud.traverse((o) => { if (o.isPoints) o.material.size = 2; });
    this.render();
  }

  // Camera centres as dots; `platformOf(imageName)` names each one's platform.
  async loadCameras(url, platformOf) {
    const text = await (await request('GET', url)).text();
    const centres = cameraCentres(text);
    const group = new THREE.Group();
    const counts = {};
    for (const [platform, colour] of Object.entries(PLATFORM_COLOURS)) {
      const mine = centres.filter((c) => (platformOf(c.name) || 'other') === platform);
      if (!mine.length) continue;
      counts[platform] = mine.length;
      const geometry = new THREE.BufferGeometry().setFromPoints(mine.map((c) => localToGltf(c.centre)));
      const material = new THREE.PointsMaterial({color: colour, size: 8, sizeAttenuation: false});
      group.add(new THREE.Points(geometry, material));
    }
    this.layers.cameras = group;
    this.scene.add(group);
    this.render();
    return counts;
  }

  show(name, visible) {
    if (this.layers[name]) this.layers[name].visible = visible;
    this.render();
  }
}
