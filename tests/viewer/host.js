// Host page of @foxglove/studio-base 1.48 (what the old studio-web package did):
// App with the data sources we test, in-memory app configuration and layouts.
"use strict";
(async () => {
  const S = window;  // the UMD bundle puts its exports on the global object
  const config = new Map([["telemetry.telemetryEnabled", false], ["telemetry.crashReportingEnabled", false]]);
  const listeners = new Map();
  const appConfiguration = {
    get: (key) => config.get(key),
    set: async (key, value) => {
      config.set(key, value);
      for (const cb of listeners.get(key) ?? []) cb(value);
    },
    addChangeListener: (key, cb) => listeners.set(key, [...(listeners.get(key) ?? []), cb]),
    removeChangeListener: (key, cb) => listeners.set(key, (listeners.get(key) ?? []).filter((x) => x !== cb)),
  };
  const layouts = new Map();  // namespace -> Map(id -> layout)
  const ns = (n) => { if (!layouts.has(n)) layouts.set(n, new Map()); return layouts.get(n); };
  const layoutStorage = {
    list: async (n) => [...ns(n).values()],
    get: async (n, id) => ns(n).get(id),
    put: async (n, layout) => { ns(n).set(layout.id, layout); return layout; },
    delete: async (n, id) => { ns(n).delete(id); },
    importLayouts: async () => {},
    migrateUnnamespacedLayouts: async () => {},
  };
  const dataSources = [
    new S.McapLocalDataSourceFactory(),
    new S.RemoteDataSourceFactory(),
    new S.FoxgloveWebSocketDataSourceFactory(),
  ];
  await S.initI18n();
  const root = document.getElementById("root");
  S.ReactDOM.render(
    S.React.createElement(S.App, {
      deepLinks: [location.href],
      appConfiguration,
      dataSources,
      layoutStorage,
      extensionLoaders: [],
      enableLaunchPreferenceScreen: false,
      enableGlobalCss: true,
    }),
    root,
  );
  window.__twsbrHostReady = true;
})().catch((e) => { window.__twsbrHostError = String(e && e.stack || e); console.error(e); });
