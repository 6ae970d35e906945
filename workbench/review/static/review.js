// Review widgets for a report page: tags, a tag selector and a note on every [data-event-id].
// Served and injected by `python -m workbench.review` (workbench/review/app.py, which
// documents the contract and the API). Plain ES2017, no dependencies, no requests except to
// this server's /_review/api.
(() => {
  "use strict";
  const API = "/_review/api";
  const UNTAGGED = "__untagged__";
  const UNREVIEWED = "__unreviewed__";       // no human tag yet: what is left to review
  let state = null;

  function el(tag, attrs = {}, ...children) {
    const node = document.createElement(tag);
    for (const [key, value] of Object.entries(attrs)) {
      if (key === "class") node.className = value;
      else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
      else node.setAttribute(key, value);
    }
    for (const child of children) {
      if (child !== null && child !== undefined) {
        node.append(typeof child === "string" ? document.createTextNode(child) : child);
      }
    }
    return node;
  }

  function newUid() {               // 32 hex digits; works outside secure contexts too
    const bytes = new Uint8Array(16);
    crypto.getRandomValues(bytes);
    return Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
  }

  async function api(method, path, body) {
    const options = { method, cache: "no-store", headers: {} };
    if (body !== undefined) {
      options.headers["Content-Type"] = "application/json";
      options.body = JSON.stringify(body);
    }
    const response = await fetch(API + path, options);
    let data = {};
    try { data = await response.json(); } catch (_) { data = { error: response.statusText }; }
    if (!response.ok) throw new Error(data.error || `${response.status} ${response.statusText}`);
    return data;
  }

  let allItems = [];                       // the page's [data-event-id] elements, found once
  const byEvent = new Map();               // event id -> its elements (a gallery item, a row)
  const items = () => allItems;
  const itemsOf = (eventId) => byEvent.get(eventId) || [];
  const tagsOf = (eventId) => (state.events[eventId] || []);

  // ------------------------------------------------------------------------------ widgets
  function chip(t) {
    const removable = t.source === "human" && t.via === "event";
    const title = [t.note, `${t.source}, ${t.author}`, t.via === "event" ? "" :
      `tagged on its ${t.via}`].filter(Boolean).join(" | ");
    return el("span", {
      class: `mwb-chip mwb-${t.source}`, "data-tag": t.tag, "data-source": t.source,
      "data-annotation-id": String(t.annotation_id), title,
    }, `#${t.tag}`, el("small", {}, t.source === "auto" ? " auto" : ` ${t.author}`),
    t.note && t.source === "human" ? el("em", {}, ` ${t.note}`) : null,
    removable ? el("button", {
      class: "mwb-remove", type: "button", title: "remove this tag",
    }, "\u00d7") : null);
  }

  // One widget is built from the vocabulary, then cloned per item (a report lists thousands of
  // errors); its buttons work through one delegated listener on the document.
  let template = null;

  function buildTemplate() {
    const select = el("select", { class: "mwb-tag", "aria-label": "tag" },
      el("option", { value: "" }, "tag\u2026"),
      ...state.vocabulary.map((v) => el("option", { value: v.name, title: v.description },
        v.name)));
    const note = el("input", {
      class: "mwb-note", type: "text", placeholder: "note", maxlength: "2000",
      "aria-label": "note",
    });
    const form = el("span", { class: "mwb-form" }, select, note,
      el("button", { class: "mwb-save", type: "button" }, "Save"),
      el("span", { class: "mwb-status", role: "status" }));
    template = el("div", { class: "mwb-review" }, el("span", { class: "mwb-chips" }), form);
  }

  function widget(eventId) {
    const box = template.cloneNode(true);
    box.dataset.reviewFor = eventId;
    if (!(eventId in state.events)) {
      for (const input of box.querySelectorAll("select, input, button")) input.disabled = true;
      box.querySelector(".mwb-status").textContent = "not an event of errors.csv";
    }
    return box;
  }

  function onWidget(event) {
    const box = event.target.closest && event.target.closest(".mwb-review");
    if (!box) return;
    event.stopPropagation();                 // the report's own handlers stay out of it
    const eventId = box.dataset.reviewFor;
    const submit = () => store(eventId, box.querySelector(".mwb-tag"),
      box.querySelector(".mwb-note"), box.querySelector(".mwb-status"));
    if (event.type === "click" && event.target.closest(".mwb-save")) submit();
    else if (event.type === "click" && event.target.closest(".mwb-remove")) {
      remove(eventId, Number(event.target.closest(".mwb-chip").dataset.annotationId));
    } else if (event.type === "keydown" && event.key === "Enter"
               && event.target.classList.contains("mwb-note")) submit();
  }

  // Elements that cannot hold the widget (void elements) or where a click on it would follow
  // a link get it right after them instead.
  const BESIDE = new Set(["A", "IMG", "INPUT", "VIDEO", "CANVAS", "SVG", "svg", "IFRAME"]);
  const boxOf = new WeakMap();

  function decorate(item) {
    const eventId = item.dataset.eventId;
    const box = widget(eventId);
    boxOf.set(item, box);
    if (BESIDE.has(item.tagName)) {
      item.after(box);
    } else if (item.tagName === "TR") {
      item.append(el("td", { class: "mwb-cell" }, box));
      const table = item.closest("table");
      const first = table && table.rows[0];
      const head = table && (table.tHead ? table.tHead.rows[0]
        : (first && first !== item && first.querySelector("th") ? first : null));
      if (head && !head.querySelector(".mwb-cell")) head.append(el("th", { class: "mwb-cell" },
        "review"));
    } else {
      item.append(box);
    }
  }

  function render(eventId) {
    for (const item of itemsOf(eventId)) {
      const chips = boxOf.get(item)?.querySelector(".mwb-chips");
      if (!chips) continue;
      chips.replaceChildren(...tagsOf(eventId).map((t) => chip(t)));
      item.classList.toggle("mwb-tagged", tagsOf(eventId).length > 0);
    }
  }

  // ------------------------------------------------------------------------------ actions
  async function store(eventId, select, note, status) {
    if (!select.value) { status.textContent = "choose a tag"; return; }
    status.className = "mwb-status";
    status.textContent = "saving\u2026";
    try {
      const result = await api("POST", "/tags", {
        event_id: eventId, tag: select.value, note: note.value, uid: newUid(),
      });
      state.events[eventId] = result.tags;
      select.value = "";
      note.value = "";
      status.textContent = "saved";
      render(eventId);
      refreshToolbar();
    } catch (error) {
      status.className = "mwb-status mwb-error";
      status.textContent = error.message;
    }
  }

  async function remove(eventId, annotationId) {
    try {
      const result = await api("DELETE", `/tags/${annotationId}`);
      state.events[eventId] = result.tags;
      render(eventId);
      refreshToolbar();
    } catch (error) {
      const first = itemsOf(eventId)[0];
      const status = first && boxOf.get(first)?.querySelector(".mwb-status");
      if (status) { status.className = "mwb-status mwb-error"; status.textContent = error.message; }
    }
  }

  // ------------------------------------------------------------------------------ filter
  function readHash() {
    const params = new URLSearchParams(location.hash.slice(1));
    return { tag: params.get("tag") || "", source: params.get("source") || "" };
  }

  function matches(eventId, filter) {
    const tags = tagsOf(eventId).filter((t) => !filter.source || t.source === filter.source);
    if (filter.tag === UNTAGGED) return tagsOf(eventId).length === 0;
    if (filter.tag === UNREVIEWED) return !tagsOf(eventId).some((t) => t.source === "human");
    if (filter.tag) return tags.some((t) => t.tag === filter.tag);
    return !filter.source || tags.length > 0;
  }

  function applyFilter() {
    const filter = readHash();
    let shown = 0;
    const all = items();
    for (const item of all) {
      const visible = matches(item.dataset.eventId, filter);
      item.classList.toggle("mwb-hidden", !visible);
      if (BESIDE.has(item.tagName)) boxOf.get(item)?.classList.toggle("mwb-hidden", !visible);
      if (visible) shown += 1;
    }
    document.getElementById("mwb-filter-tag").value = filter.tag;
    document.getElementById("mwb-filter-source").value = filter.source;
    const tagged = [...byEvent.keys()].filter((e) => tagsOf(e).length > 0).length;
    document.getElementById("mwb-count").textContent =
      `${shown} of ${all.length} items shown; ${tagged} of ${byEvent.size} events tagged`;
  }

  function setFilter() {
    const params = new URLSearchParams();
    const tag = document.getElementById("mwb-filter-tag").value;
    const source = document.getElementById("mwb-filter-source").value;
    if (tag) params.set("tag", tag);
    if (source) params.set("source", source);
    history.replaceState(null, "", params.toString() ? `#${params}` : location.pathname);
    applyFilter();
  }

  function refreshToolbar() { applyFilter(); }

  function toolbar() {
    const tag = el("select", { id: "mwb-filter-tag", "aria-label": "filter by tag",
      onchange: setFilter },
    el("option", { value: "" }, "all tags"), el("option", { value: UNTAGGED }, "untagged"),
    el("option", { value: UNREVIEWED }, "no human tag yet"),
    ...state.vocabulary.map((v) => el("option", { value: v.name }, v.name)));
    const source = el("select", { id: "mwb-filter-source", "aria-label": "filter by source",
      onchange: setFilter },
    el("option", { value: "" }, "human and auto"), el("option", { value: "human" }, "human"),
    el("option", { value: "auto" }, "auto"));
    return el("div", { id: "mwb-toolbar", title: `tags are saved to ${state.database}` },
      el("strong", {}, "Review"), tag, source, el("span", { id: "mwb-count" }),
      el("button", { id: "mwb-selection-button", type: "button", onclick: showSelection,
        title: "the events of what you selected in the last viewer opened from this page" },
      "Tag the viewer's selection"), el("div", { id: "mwb-selection" }));
  }

  // ------------------------------------------------------------------- viewer selection
  // A box selected in rerun's web viewer (opened from a viewer link of this page) is read by
  // the server (GET /_review/api/selection); its events get the same widgets as the page's.
  async function showSelection() {
    const bar = document.getElementById("mwb-selection");
    bar.replaceChildren(el("span", { class: "mwb-status" }, "reading the viewer\u2026"));
    let result;
    try {
      result = await api("GET", "/selection");
    } catch (error) {
      bar.replaceChildren(el("span", { class: "mwb-status mwb-error" }, error.message));
      return;
    }
    if (!result.available || !result.events.length) {
      const why = !result.available ? result.reason
        : `the selection (${describe(result.items)}) names no error event of this report` +
          (result.frame !== null && result.frame !== undefined ? ` at frame ${result.frame}` : "");
      bar.replaceChildren(el("span", { class: "mwb-status" }, why));
      return;
    }
    const rows = result.events.map((eventId) => {
      const item = el("div", { class: "mwb-selected", "data-selected-event": eventId },
        el("code", {}, eventId));
      const box = widget(eventId);
      item.append(box);
      boxOf.set(item, box);
      if (!byEvent.has(eventId)) byEvent.set(eventId, []);
      byEvent.get(eventId).push(item);
      return item;
    });
    bar.replaceChildren(el("span", {}, `viewer: sequence ${result.sequence}, frame ` +
      `${result.frame}: `), ...rows);
    for (const eventId of result.events) render(eventId);
  }

  function describe(items) {
    return (items || []).map((i) => JSON.stringify(i)).join(", ") || "nothing";
  }

  // ------------------------------------------------------------------------------ start
  async function start() {
    try {
      state = await api("GET", "/state");
    } catch (error) {
      document.body.prepend(el("div", { id: "mwb-toolbar", class: "mwb-error" },
        `review: could not load the tags (${error.message})`));
      return;
    }
    allItems = Array.from(document.querySelectorAll("[data-event-id]"));
    for (const item of allItems) {
      const eventId = item.dataset.eventId;
      if (!byEvent.has(eventId)) byEvent.set(eventId, []);
      byEvent.get(eventId).push(item);
    }
    document.body.prepend(toolbar());
    buildTemplate();
    for (const item of allItems) decorate(item);
    document.addEventListener("click", onWidget, true);
    document.addEventListener("keydown", onWidget, true);
    for (const eventId of byEvent.keys()) render(eventId);
    window.addEventListener("hashchange", applyFilter);
    applyFilter();
    document.body.dataset.mwbReady = "true";
  }

  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", start);
  else start();
})();
