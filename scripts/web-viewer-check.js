// Opens `clmarl train --serve-web`'s page in headless Debian Chromium (driven by
// playwright-core, which never downloads a browser of its own), waits until the web
// viewer has opened the run's gRPC stream and received data from it, and saves a
// screenshot:
//   NODE_PATH=~/.cache/clmarl/node/node_modules node scripts/web-viewer-check.js URL OUT.png [SECONDS]
// Exit status 0 when the stream was opened and answered; 1 with the reason otherwise.
const { chromium } = require('playwright-core');

(async () => {
  const [url, out, seconds] = process.argv.slice(2);
  const limitMs = 1000 * Number(seconds || 90);
  const browser = await chromium.launch({
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    // This machine's network is closed: no background connections; WebGL on the CPU.
    args: ['--no-sandbox', '--disable-quic', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync', '--enable-unsafe-swiftshader',
      '--use-angle=swiftshader', '--ignore-gpu-blocklist'],
  });
  let streamed = null;
  const page = await browser.newPage({ viewport: { width: 1600, height: 900 } });
  page.on('response', (r) => {
    if (r.url().includes('MessageProxyService/ReadMessages')) streamed = r.status();
  });
  const start = Date.now();
  await page.goto(url);
  while (streamed === null && Date.now() - start < limitMs) await page.waitForTimeout(250);
  // The viewer draws what arrived in the next frames (software WebGL is slow).
  if (streamed === 200) await page.waitForTimeout(Number(process.env.SHOT_AFTER_MS || 15000));
  // SHOT_PAUSE=1: pause the timeline (Space) so the plots stop following the cursor, and
  // double-click each plot at SHOT_PLOTS="x,y;x,y" (egui_plot fits the data again).
  if (streamed === 200 && process.env.SHOT_PAUSE) {
    await page.mouse.click(1000, 450);
    await page.keyboard.press('Space');
    for (const xy of (process.env.SHOT_PLOTS || '').split(';').filter(Boolean)) {
      const [x, y] = xy.split(',').map(Number);
      await page.mouse.dblclick(x, y);
      await page.waitForTimeout(300);
    }
    await page.waitForTimeout(3000);
  }
  await page.screenshot({ path: out });
  await browser.close();
  if (streamed !== 200) {
    console.error(streamed === null
      ? `the web viewer did not open the stream within ${limitMs / 1000} s`
      : `the stream answered the web viewer with HTTP ${streamed}`);
    process.exit(1);
  }
  console.log(`the web viewer read the stream (HTTP 200) after ${((Date.now() - start) / 1000).toFixed(1)} s; screenshot ${out}`);
})().catch((e) => { console.error(e); process.exit(1); });
