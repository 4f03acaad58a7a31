// The console's only client of the citymesh REST API (api/openapi.yaml), on the console's own
// origin. The user's token is the one secret the browser keeps: in sessionStorage (gone with the
// tab), or in localStorage when the user asks to be remembered on this device.
const KEY = 'citymesh.token';

export function token() {
  return sessionStorage.getItem(KEY) || localStorage.getItem(KEY) || '';
}

export function setToken(value, remember) {
  clearToken();
  (remember ? localStorage : sessionStorage).setItem(KEY, value);
}

export function clearToken() {
  sessionStorage.removeItem(KEY);
  localStorage.removeItem(KEY);
}

export class ApiError extends Error {
  constructor(status, problem) {
    const detail = problem && (problem.detail || problem.title);
    super(detail ? `${detail}${problem.field ? ` (${problem.field})` : ''}` : `HTTP ${status}`);
    this.status = status;
    this.problem = problem;
  }
}

export function authHeaders(extra = {}) {
  return {Authorization: `Bearer ${token()}`, ...extra};
}

// fetch with the token; a problem+json answer becomes an ApiError naming the field at fault.
export async function request(method, path, {body, headers = {}, signal} = {}) {
  const init = {method, headers: authHeaders(headers), signal};
  if (body !== undefined) init.body = body;
  const response = await fetch(path, init);
  if (!response.ok) {
    let problem = null;
    try { problem = await response.json(); } catch { /* not JSON */ }
    throw new ApiError(response.status, problem);
  }
  return response;
}

export async function json(method, path, value) {
  const options = value === undefined ? {} :
    {body: typeof value === 'string' ? value : JSON.stringify(value),
     headers: {'Content-Type': 'application/json'}};
  const response = await request(method, path, options);
  const text = await response.text();
  return text ? JSON.parse(text) : null;
}

// Server-Sent Events of GET /jobs/{id}/events, read with fetch so that the token travels in the
// Authorization header rather than in the URL (EventSource cannot send headers). Calls
// onEvent(type, data) per event; resolves when the server ends the stream (the job finished).
export async function readEvents(path, onEvent, signal) {
  const response = await request('GET', path, {headers: {Accept: 'text/event-stream'}, signal});
  const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffered = '';
  for (;;) {
    const {value, done} = await reader.read();
    if (done) return;
    buffered += value;
    let end;
    while ((end = buffered.indexOf('\n\n')) >= 0) {
      const block = buffered.slice(0, end);
      buffered = buffered.slice(end + 2);
      let type = 'message';
      const data = [];
      for (const line of block.split('\n')) {
        if (line.startsWith('event:')) type = line.slice(6).trim();
        else if (line.startsWith('data:')) data.push(line.slice(5).replace(/^ /, ''));
      }
      if (data.length) onEvent(type, data.join('\n'));
    }
  }
}
