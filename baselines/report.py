"""The leaderboard as one self-contained HTML page: ``leaderboard.html`` beside the md.

The page holds everything it shows, so it opens offline and can be mailed as one file: the
ranked tables with their intervals (the md's own tables, converted), every figure as an
embedded PNG, and per task each policy's replay as a small canvas player (play, pause, a
slider to scrub, the time and the estimate's error) over the same episode the GIF shows. The
replay data are the recorded tracks subsampled to at most :data:`REPLAY_FRAMES` frames and
rounded to the metre, as JSON inside the page; the player is a few dozen lines of plain
JavaScript with no library.
"""

from __future__ import annotations

import base64
import html
import json
import re
from pathlib import Path

import numpy as np

from .replay import frame_indices

#: Frames per embedded replay at most (a 1500-step episode becomes 300 frames of 5 s).
REPLAY_FRAMES = 300

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:70em;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}
td,th{border:1px solid #ccc;padding:.25em .5em;text-align:left}
th{background:#f3f3f3}
code{background:#f5f5f5;padding:0 .2em}
img{max-width:100%;margin:.4em 0;border:1px solid #eee}
.replay{display:inline-block;margin:.5em 1em .5em 0;vertical-align:top}
.replay canvas{border:1px solid #ccc;display:block}
.replay .bar{display:flex;gap:.5em;align-items:center;font-size:.85em}
.replay input[type=range]{flex:1}
.note{color:#555;font-size:.9em}
"""

# The player: pure functions first (bounds, project, frameText), then the DOM glue, so the
# arithmetic can be checked without a browser (tests run it under node).
_JS = r"""
function bounds(r){
  let lo=[Infinity,Infinity],hi=[-Infinity,-Infinity];
  const see=(p)=>{for(let d=0;d<2;d++){lo[d]=Math.min(lo[d],p[d]);hi[d]=Math.max(hi[d],p[d]);}};
  r.uav.forEach(f=>f.forEach(see));r.truth.forEach(see);
  const pad=Math.max(hi[0]-lo[0],hi[1]-lo[1])*0.05+1000;
  const c=[(lo[0]+hi[0])/2,(lo[1]+hi[1])/2],half=Math.max(hi[0]-lo[0],hi[1]-lo[1])/2+pad;
  return {x0:c[0]-half,y0:c[1]-half,size:2*half};
}
function project(b,w,h,p){return [(p[0]-b.x0)/b.size*w,h-(p[1]-b.y0)/b.size*h];}
function frameText(r,k){
  const e=r.estimate[k],t=r.truth[k],err=Math.hypot(e[0]-t[0],e[1]-t[1]);
  return "t = "+Math.round(r.t[k])+" s, error "+(err<1000?err.toFixed(0)+" m":(err/1000).toFixed(2)+" km");
}
function draw(ctx,r,b,k){
  const w=ctx.canvas.width,h=ctx.canvas.height;
  ctx.clearRect(0,0,w,h);
  const colors=["#1f77b4","#ff7f0e","#2ca02c","#d62728","#9467bd","#8c564b"];
  const line=(pts,color,width)=>{ctx.strokeStyle=color;ctx.lineWidth=width;ctx.beginPath();
    pts.forEach((p,i)=>{const q=project(b,w,h,p);i?ctx.lineTo(q[0],q[1]):ctx.moveTo(q[0],q[1]);});ctx.stroke();};
  const dot=(p,color,rad)=>{const q=project(b,w,h,p);ctx.fillStyle=color;ctx.beginPath();ctx.arc(q[0],q[1],rad,0,2*Math.PI);ctx.fill();};
  if(r.standoff>0){const q=project(b,w,h,r.truth[k]);ctx.strokeStyle="#d62728";ctx.setLineDash([4,3]);ctx.lineWidth=1;
    ctx.beginPath();ctx.arc(q[0],q[1],r.standoff/b.size*w,0,2*Math.PI);ctx.stroke();ctx.setLineDash([]);}
  line(r.truth.slice(0,k+1),"#000",1.5);
  for(let i=0;i<r.uav[0].length;i++){const c=colors[i%colors.length];
    line(r.uav.slice(0,k+1).map(f=>f[i]),c,1.2);dot(r.uav[k][i],c,3.5);}
  dot(r.truth[k],"#000",4);dot(r.estimate[k],"#e377c2",3);
}
function player(el){
  const r=JSON.parse(el.querySelector("script").textContent),cv=el.querySelector("canvas"),ctx=cv.getContext("2d");
  const slider=el.querySelector("input"),btn=el.querySelector("button"),label=el.querySelector("span");
  const b=bounds(r);let k=0,timer=null;slider.max=r.t.length-1;
  const show=()=>{draw(ctx,r,b,k);slider.value=k;label.textContent=frameText(r,k);el.dataset.frame=k;};
  const stop=()=>{clearInterval(timer);timer=null;btn.textContent="play";};
  btn.onclick=()=>{if(timer){stop();return;}if(k>=r.t.length-1)k=0;btn.textContent="pause";
    timer=setInterval(()=>{k=Math.min(k+1,r.t.length-1);show();if(k>=r.t.length-1)stop();},1000/60);};
  slider.oninput=()=>{k=+slider.value;show();};
  show();
}
if(typeof document!=="undefined"){document.querySelectorAll(".replay").forEach(player);}
if(typeof module!=="undefined"){module.exports={bounds,project,frameText};}
"""


def replay_data(tracks: dict, dt: float = 1.0, standoff: float = 0.0, frames: int = REPLAY_FRAMES) -> dict:
    """The JSON the player reads: ``t`` [s], ``uav`` ``[k][i] = (x, y)``, ``truth`` and ``estimate``
    ``[k] = (x, y)`` [m, rounded], at most ``frames`` evenly spaced steps, and the keep-out radius."""
    uav, truth, est = (np.asarray(tracks[k], dtype=float) for k in ("uav", "truth", "estimate"))
    idx = frame_indices(len(truth), frames)
    return {
        "t": [round(float(i * dt), 3) for i in idx],
        "uav": np.round(uav[idx]).astype(int).tolist(),
        "truth": np.round(truth[idx]).astype(int).tolist(),
        "estimate": np.round(est[idx]).astype(int).tolist(),
        "standoff": float(standoff),
    }


def _inline(text: str) -> str:
    # the md's inline markup: `code`, **bold** and *emphasis*, the rest escaped
    out = html.escape(text, quote=False)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    out = re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", out)
    return re.sub(r"(?<![\w*])\*([^*\s](?:[^*]*[^*\s])?)\*(?![\w*])", r"<em>\1</em>", out)


def markdown_to_html(md: str) -> str:
    """The subset of markdown the leaderboard writes: headings, pipe tables, images, paragraphs.

    Images are left as ``<img>`` with their path (the caller embeds them); consecutive text
    lines are one paragraph (as markdown reads a wrapped paragraph), escaped; ``> `` lines a note.
    """
    out, table, para = [], [], []

    def flush():
        if para:
            kind, lines = para[0], para[1:]
            cls = ' class="note"' if kind == "note" else ""
            out.append(f"<p{cls}>{_inline(' '.join(lines))}</p>")
            para.clear()
        if table:
            rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in table]
            head, body = rows[0], [r for r in rows[1:] if not all(re.fullmatch(r":?-{3,}:?", c) for c in r)]
            out.append(
                "<table><tr>"
                + "".join(f"<th>{_inline(c)}</th>" for c in head)
                + "</tr>"
                + "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in body)
                + "</table>"
            )
            table.clear()

    def text(kind, line):
        if para and para[0] != kind:
            flush()
        if not para:
            para.append(kind)
        para.append(line.strip())

    for line in md.splitlines():
        if line.lstrip().startswith("|"):
            if para:
                flush()
            table.append(line)
            continue
        if table:
            flush()
        if not line.strip():
            flush()
        elif m := re.match(r"(#{1,4}) (.*)", line):
            flush()
            n = len(m.group(1))
            out.append(f"<h{n}>{_inline(m.group(2))}</h{n}>")
        elif imgs := re.findall(r"!\[([^\]]*)\]\(([^)]+)\)", line):
            flush()
            out += [f'<img alt="{html.escape(a)}" src="{html.escape(s)}">' for a, s in imgs]
        elif line.startswith("> "):
            text("note", line[2:])
        elif line.startswith("- "):  # a list item starts its own paragraph
            flush()
            text("p", line)
        else:
            text("p", line)
    flush()
    return "\n".join(out)


def _embed_images(body: str, root: Path) -> str:
    def sub(m):
        path = root / html.unescape(m.group(1))
        if not path.is_file() or path.suffix.lower() not in (".png", ".gif"):
            return m.group(0)
        mime = "image/png" if path.suffix.lower() == ".png" else "image/gif"
        return f'src="data:{mime};base64,{base64.b64encode(path.read_bytes()).decode()}"'

    return re.sub(r'src="([^"]+)"', sub, body)


def player_html(label: str, data: dict) -> str:
    """One replay player: a canvas, play/pause, a scrubbing slider and the time/error readout."""
    payload = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    return (
        f'<div class="replay" data-policy="{html.escape(label)}"><b>{html.escape(label)}</b>'
        '<canvas width="360" height="360"></canvas>'
        '<div class="bar"><button type="button">play</button><input type="range" min="0" value="0">'
        f'<span></span></div><script type="application/json">{payload}</script></div>'
    )


def render(md: str, root: Path, replays: dict[str, dict[str, dict]], run_id: str, title: str = "") -> str:
    """The page: ``md`` (the leaderboard's markdown) as HTML with its images from ``root``
    embedded, and after each task's section its replay players (``replays[task][policy]`` is
    :func:`replay_data`)."""
    parts = re.split(r"(?m)^(?=## )", md)
    body = []
    for part in parts:
        body.append(markdown_to_html(part))
        m = re.match(r"## (\S+)", part)
        if m and replays.get(m.group(1)):
            body.append("<h3>Replays</h3>")
            body += [player_html(p, d) for p, d in replays[m.group(1)].items()]
    page = _embed_images("\n".join(body), root)
    return (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        f'<meta name="run-id" content="{html.escape(run_id)}">'
        f"<title>{html.escape(title or 'uavtrack leaderboard')}</title><style>{_CSS}</style></head>"
        f"<body>{page}<script>{_JS}</script></body></html>"
    )


def write_report(path: Path, md: str, root: Path, replays: dict, run_id: str) -> Path:
    """Write the page to ``path`` (atomically), images read from ``root``; returns ``path``."""
    from .atomic import write_text

    return write_text(path, render(md, root, replays, run_id))


def player_script() -> str:
    """The player's JavaScript (for tests that run its pure functions outside a browser)."""
    return _JS
