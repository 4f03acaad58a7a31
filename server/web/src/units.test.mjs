// Unit tests of the console's pure functions (node --test; ctest web/units): the camera centres
// read from COLMAP images.txt and the folder-path handling of uploads.
import assert from 'node:assert/strict';
import test from 'node:test';

import {cameraCentres} from './viewer.js';
import {stripCommonFolder} from './upload.js';

test('camera centre is -R^T t of the COLMAP pose', () => {
  // Identity rotation: C = -t. A 90° turn about z (qw = qz = cos 45°): R = [[0,-1,0],[1,0,0],[0,0,1]],
  // C = -Rᵀ t, with t = (1, 2, 3): Rᵀ t = (2, -1, 3), so C = (-2, 1, -3).
  const h = Math.SQRT1_2;
  const text = ['# Image list', '1 1 0 0 0 1 2 3 1 images/aerial/0001_nadir.jpg', '10 20 -1',
                `2 ${h} 0 0 ${h} 1 2 3 1 images/mms/a b.jpg`, ''].join('\n');
  const [a, b] = cameraCentres(text);
  assert.equal(a.name, 'images/aerial/0001_nadir.jpg');
  assert.deepEqual([a.centre.x, a.centre.y, a.centre.z], [-1, -2, -3]);
  assert.equal(b.name, 'images/mms/a b.jpg');  // names may hold spaces
  for (const [got, want] of [[b.centre.x, -2], [b.centre.y, 1], [b.centre.z, -3]]) {
    assert.ok(Math.abs(got - want) < 1e-12, `${got} != ${want}`);
  }
});

test('an image without observations (an empty POINTS2D line) keeps the pairs in step', () => {
  const text = '1 1 0 0 0 0 0 0 1 x.jpg\n\n2 1 0 0 0 0 0 5 1 y.jpg\n';
  assert.deepEqual(cameraCentres(text).map((c) => c.name), ['x.jpg', 'y.jpg']);
});

test('a chosen folder loses its own name; files outside the block folder are dropped', () => {
  const f = (path) => ({path, file: null});
  assert.deepEqual(stripCommonFolder([f('tiny7/block.json'), f('tiny7/images/a.jpg'), f('other/x')])
    .map((i) => i.path), ['block.json', 'images/a.jpg']);
  assert.deepEqual(stripCommonFolder([f('block.json'), f('images/a.jpg')]).map((i) => i.path),
                   ['block.json', 'images/a.jpg']);
});

test('block.json is read out of a .tar and a .tar.gz of the block folder', async () => {
  const {execFileSync} = await import('node:child_process');
  const fs = await import('node:fs');
  const os = await import('node:os');
  const path = await import('node:path');
  const {blockJsonFromTar, isArchive} = await import('./upload.js');
  const dir = fs.mkdtempSync(path.join(os.tmpdir(), 'citymesh-web-tar-'));
  try {
    const block = path.join(dir, 'myblock-with-a-rather-long-folder-name-'.repeat(3));  // > 100 chars
    fs.mkdirSync(path.join(block, 'images'), {recursive: true});
    fs.writeFileSync(path.join(block, 'images', 'a.jpg'), Buffer.alloc(1500, 7));
    fs.writeFileSync(path.join(block, 'block.json'), '{"format": "citymesh-block/1"}');
    for (const name of ['b.tar', 'b.tar.gz']) {
      execFileSync('tar', [name.endsWith('gz') ? '-czf' : '-cf', path.join(dir, name), '-C', dir,
                           path.basename(block)]);
      const file = new File([fs.readFileSync(path.join(dir, name))], name);
      assert.ok(isArchive(file));
      assert.equal(await blockJsonFromTar(file), '{"format": "citymesh-block/1"}', name);
    }
    const none = new File([Buffer.alloc(1024)], 'empty.tar');
    assert.equal(await blockJsonFromTar(none), null);
    assert.ok(!isArchive(new File([], 'block.zip')));
  } finally {
    fs.rmSync(dir, {recursive: true, force: true});
  }
});
