// Drives Debian's Chromium through playwright-core for tests/viewer.rs and
// scripts/viewer-screenshot. Commands arrive one per line on stdin, answers leave one JSON
// line each on stdout:
//
//   open URL                  open the page; answer when its first poll has drawn (or at
//                             once with signin: true when it is the sign-in page)
//   signin TOKEN              on the sign-in page: submit TOKEN, then as `open`
//   tile KEY CHANNEL          wait (20 s at most) until the picture KEY ("level/x/y") has
//                             loaded with lit pixels in CHANNEL (r, g or b); answer its counts
//   absent KEY                answer whether the picture KEY has no source (no data there)
//   poses N                   wait until at least N upload poses are drawn
//   vectors N                 wait until at least N vector elements are drawn; answer their
//                             count and the panel's note
//   status                    the page's status line and whether it reloaded since `open`
//   settle                    wait until every picture with a source has loaded
//   screenshot PATH           a PNG of the page
//   quit
//
// The environment: HRMAP_BROWSER_ENV (scripts/browser-env's folder with playwright-core),
// HRMAP_CHROMIUM (default /usr/bin/chromium).
import { createRequire } from "node:module";
import readline from "node:readline";

const env = process.env.HRMAP_BROWSER_ENV;
if (!env) {
  console.error("HRMAP_BROWSER_ENV is not set (scripts/browser-env prints it)");
  process.exit(2);
}
const { chromium } = createRequire(env + "/package.json")("playwright-core");
const browser = await chromium.launch({
  executablePath: process.env.HRMAP_CHROMIUM || "/usr/bin/chromium",
  headless: true,
  args: [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
  ],
});
const page = await browser.newPage({ viewport: { width: 1280, height: 800 } });
const logs = [];
page.on("console", (m) => logs.push(m.type() + ": " + m.text()));
page.on("pageerror", (e) => logs.push("pageerror: " + e.message));

const answer = (o) => process.stdout.write(JSON.stringify(o) + "\n");

async function waitFor(what, fn, arg, timeoutMs = 20000) {
  try {
    const handle = await page.waitForFunction(fn, arg, { timeout: timeoutMs, polling: 100 });
    return await handle.jsonValue();
  } catch (e) {
    throw new Error(what + ": " + e.message.split("\n")[0] + "; page log: " + JSON.stringify(logs));
  }
}

// In the page: the lit pixels of picture `key` per channel, once it has loaded.
function litPixels([key, channel]) {
  const img = document.querySelector('img.hrmap-tile[data-key="' + key + '"]');
  if (!img || img.dataset.loaded !== "1" || !img.complete || !img.naturalWidth) return null;
  const c = document.createElement("canvas");
  c.width = img.naturalWidth;
  c.height = img.naturalHeight;
  const g = c.getContext("2d");
  g.drawImage(img, 0, 0);
  const data = g.getImageData(0, 0, c.width, c.height).data;
  const lit = [0, 0, 0];
  for (let p = 0; p < data.length; p += 4) {
    for (let k = 0; k < 3; k++) if (data[p + k] > 0) lit[k]++;
  }
  const want = { r: 0, g: 1, b: 2 }[channel];
  return lit[want] > 0 ? { key, src: img.getAttribute("src"), lit } : null;
}

const commands = {
  async open(url) {
    const response = await page.goto(url);
    if (await page.$("form#signin")) {
      return { signin: true, status: response.status(), title: await page.title() };
    }
    await page.evaluate(() => { window.hrmapNotReloaded = true; });
    const polls = await waitFor("first poll", () => {
      const s = document.getElementById("hrmap-status");
      return s && Number(s.dataset.polls || 0) >= 1 ? Number(s.dataset.polls) : null;
    });
    return { signin: false, status: response.status(), polls, title: await page.title() };
  },
  async signin(token) {
    await page.fill('input[name="token"]', token);
    await Promise.all([page.waitForEvent("load"), page.click('button[type="submit"]')]);
    await page.evaluate(() => { window.hrmapNotReloaded = true; });
    const polls = await waitFor("first poll after signing in", () => {
      const s = document.getElementById("hrmap-status");
      return s && Number(s.dataset.polls || 0) >= 1 ? Number(s.dataset.polls) : null;
    });
    return { polls, title: await page.title() };
  },
  async tile(key, channel) {
    return await waitFor("picture " + key + " lit in " + channel, litPixels, [key, channel]);
  },
  async absent(key) {
    return await page.evaluate((key) => {
      const img = document.querySelector('img.hrmap-tile[data-key="' + key + '"]');
      return { key, shown: !!img, src: img ? img.getAttribute("src") : null };
    }, key);
  },
  async poses(n) {
    const count = await waitFor(n + " poses", (n) => {
      const c = document.querySelectorAll("path.hrmap-pose").length;
      return c >= n ? c : null;
    }, Number(n));
    return { poses: count };
  },
  async vectors(n) {
    const count = await waitFor(n + " vectors", (n) => {
      const c = document.querySelectorAll("path.hrmap-vector").length;
      return c >= n ? c : null;
    }, Number(n));
    const note = await page.evaluate(() => document.getElementById("hrmap-vectors").textContent);
    return { vectors: count, note };
  },
  async status() {
    return await page.evaluate(() => ({
      status: document.getElementById("hrmap-status").textContent,
      head: Number(document.getElementById("hrmap-status").dataset.head),
      notReloaded: window.hrmapNotReloaded === true,
      tiles: document.querySelectorAll("img.hrmap-tile").length,
    }));
  },
  async settle() {
    // Every picture with a source has loaded (or failed).
    const pending = await waitFor("pictures loaded", () => {
      const imgs = [...document.querySelectorAll("img.hrmap-tile[src]")];
      return imgs.every((i) => i.dataset.loaded === "1" || i.dataset.loaded === "error") ? imgs.length : null;
    });
    return { pictures: pending };
  },
  async screenshot(path) {
    await page.screenshot({ path });
    return { path };
  },
};

const lines = readline.createInterface({ input: process.stdin });
for await (const line of lines) {
  const [cmd, ...args] = line.trim().split(/\s+/);
  if (!cmd) continue;
  if (cmd === "quit") break;
  try {
    if (!commands[cmd]) throw new Error("unknown command " + cmd);
    answer({ ok: true, cmd, ...(await commands[cmd](...args)) });
  } catch (e) {
    answer({ ok: false, cmd, error: e.message });
  }
}
await browser.close();
