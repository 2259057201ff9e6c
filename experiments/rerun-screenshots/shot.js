// Screenshot of a page in headless Chromium (software rasteriser), for experiments/rerun-screenshots/README.md.
// Usage: node shot.js URL OUT.png [WIDTH HEIGHT WAIT_MS]
const { chromium } = require('playwright-core');
(async () => {
  const [url, out, w = '1600', h = '900', wait = '25000'] = process.argv.slice(2);
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', headless: true,
    args: ['--no-sandbox', '--disable-quic', '--no-first-run', '--disable-background-networking',
           '--disable-component-update', '--disable-sync', '--use-gl=angle', '--use-angle=swiftshader',
           '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist'] });
  const page = await browser.newPage({ viewport: { width: +w, height: +h } });
  page.on('console', m => { if (m.type() === 'error') console.log('console:', m.text().slice(0, 200)); });
  await page.goto(url);
  await page.waitForTimeout(+wait);
  await page.screenshot({ path: out });
  await browser.close();
})();
