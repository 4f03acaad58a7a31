// Unit tests of the console's pure functions (node --test; ctest web/units): the camera centres
// read from COLMAP images.txt, the folder-path handling of uploads and block.json read out of
// .tar, .tar.gz and .zip archives.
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
    // A POSIX (pax) tar as Python writes it: the long name is in an 'x' header.
    execFileSync('python3', ['-c', `import tarfile, sys
with tarfile.open(sys.argv[1], 'w', format=tarfile.PAX_FORMAT) as t: t.add(sys.argv[2], arcname=sys.argv[3])`,
                             path.join(dir, 'pax.tar'), block, path.basename(block)]);
    assert.equal(await blockJsonFromTar(new File([fs.readFileSync(path.join(dir, 'pax.tar'))], 'pax.tar')),
                 '{"format": "citymesh-block/1"}', 'pax.tar');
  } finally {
    fs.rmSync(dir, {recursive: true, force: true});
  }
});

test('block.json is read out of a .zip: stored, deflated, zip64, under one folder', async () => {
  const {execFileSync} = await import('node:child_process');
  const fs = await import('node:fs');
  const os = await import('node:os');
  const path = await import('node:path');
  const {blockJsonFromArchive, blockJsonFromZip, isArchive} = await import('./upload.js');
  const dir = fs.mkdtempSync(path.join(os.tmpdir(), 'citymesh-web-zip-'));
  const manifest = JSON.stringify({format: 'citymesh-block/1', note: 'x'.repeat(5000)});
  // Python's zipfile writes ZIP_STORED, ZIP_DEFLATED and a zip64 extra field in the local header
  // (force_zip64); a comment after the directory moves the end record.
  const make = (name, method, inner, zip64) => execFileSync('python3', ['-c', `import zipfile, sys
with zipfile.ZipFile(sys.argv[1], 'w', compression=int(sys.argv[2])) as z:
    z.comment = b'a comment after the central directory'
    z.writestr(sys.argv[3] + 'images/a.jpg', bytes(3000))
    with z.open(sys.argv[3] + 'block.json', 'w', force_zip64=sys.argv[5] == '1') as f:
        f.write(sys.argv[4].encode())`, path.join(dir, name), String(method), inner, manifest, zip64 ? '1' : '0']);
  try {
    for (const [name, method, inner, zip64] of [['stored.zip', 0, '', false], ['deflated.zip', 8, 'myblock/', false],
                                                ['zip64-local.zip', 8, '', true]]) {
      make(name, method, inner, zip64);
      const file = new File([fs.readFileSync(path.join(dir, name))], name);
      assert.ok(isArchive(file), name);
      assert.equal(await blockJsonFromArchive(file), manifest, name);
    }
    assert.equal(await blockJsonFromZip(new File([Buffer.alloc(100)], 'junk.zip')), null);
    assert.equal(await blockJsonFromZip(zip64Directory(manifest)), manifest, 'zip64 directory');
    // Damaged: the zip64 locator points past the end of the file.
    const damaged = Buffer.from(await zip64Directory(manifest).arrayBuffer());
    damaged.writeBigUInt64LE(1n << 40n, damaged.length - 22 - 12);
    assert.equal(await blockJsonFromArchive(new File([damaged], 'damaged.zip')), null);
    // A zip without block.json, and one folder too deep: no manifest.
    make('deep.zip', 8, 'a/b/', false);
    assert.equal(await blockJsonFromZip(new File([fs.readFileSync(path.join(dir, 'deep.zip'))], 'deep.zip')), null);
  } finally {
    fs.rmSync(dir, {recursive: true, force: true});
  }
});

// A zip as writers make it past 4 GiB: the central directory's sizes and offset read 0xffffffff
// and sit in a zip64 extra field, the end record's too, with a zip64 end record and locator.
// (Python only writes these for entries that are really that large.) One stored entry.
function zip64Directory(text) {
  const name = Buffer.from('block.json');
  const data = Buffer.from(text);
  const local = Buffer.alloc(30);
  local.writeUInt32LE(0x04034b50, 0);
  local.writeUInt16LE(45, 4);
  local.writeUInt16LE(name.length, 26);
  const extra = Buffer.alloc(4 + 24);
  extra.writeUInt16LE(0x0001, 0);
  extra.writeUInt16LE(24, 2);
  extra.writeBigUInt64LE(BigInt(data.length), 4);  // size
  extra.writeBigUInt64LE(BigInt(data.length), 12);  // compressed size
  extra.writeBigUInt64LE(0n, 20);  // local header offset
  const central = Buffer.alloc(46);
  central.writeUInt32LE(0x02014b50, 0);
  central.writeUInt16LE(45, 4);
  central.writeUInt16LE(45, 6);
  central.writeUInt32LE(0xffffffff, 20);
  central.writeUInt32LE(0xffffffff, 24);
  central.writeUInt16LE(name.length, 28);
  central.writeUInt16LE(extra.length, 30);
  central.writeUInt32LE(0xffffffff, 42);
  const directory = Buffer.concat([central, name, extra]);
  const directoryOffset = local.length + name.length + data.length;
  const record = Buffer.alloc(56);
  record.writeUInt32LE(0x06064b50, 0);
  record.writeBigUInt64LE(44n, 4);
  record.writeBigUInt64LE(1n, 24);
  record.writeBigUInt64LE(1n, 32);
  record.writeBigUInt64LE(BigInt(directory.length), 40);
  record.writeBigUInt64LE(BigInt(directoryOffset), 48);
  const locator = Buffer.alloc(20);
  locator.writeUInt32LE(0x07064b50, 0);
  locator.writeBigUInt64LE(BigInt(directoryOffset + directory.length), 8);
  locator.writeUInt32LE(1, 16);
  const end = Buffer.alloc(22);
  end.writeUInt32LE(0x06054b50, 0);
  end.writeUInt16LE(0xffff, 8);
  end.writeUInt16LE(0xffff, 10);
  end.writeUInt32LE(0xffffffff, 12);
  end.writeUInt32LE(0xffffffff, 16);
  return new File([local, name, data, directory, record, locator, end], 'big.zip');
}
