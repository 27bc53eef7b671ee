// The study report as PDF (Typst), from the same context as study.html.j2 (omotion.reports.study.study_context).
// Every string arrives as data (sys.inputs "data": JSON; "fig-trend-<i>": SVG) and is shown as text: nothing
// from an input file is ever read as Typst markup, so `#`, `$`, `*`, `_`, `@`, `<`, `\` need no escaping.
#let d = json(bytes(sys.inputs.at("data")))
#let L = d.L
#let ink = rgb("#1b1f24")
#let muted = rgb("#5b6570")
#let line-c = rgb("#d5dbe1")
#let head-bg = rgb("#f1f4f7")
#let fail-bg = rgb("#fdecea")
#let badge-c = (pass: rgb("#1e7b34"), warn: rgb("#a86400"), fail: rgb("#b3261e"), "none": rgb("#5b6570"))
#let dash(s) = if s == none or s == "" { L.dash } else { s }

#set document(title: d.text.doc_title, author: "omotion " + d.version)
#set text(lang: d.lang, font: ("DejaVu Sans", "Libertinus Serif"), size: 8.5pt, fill: ink)
#set par(justify: false, leading: 0.55em)
#set page(
  paper: d.paper,
  margin: (x: 12mm, top: 14mm, bottom: 16mm),
  footer: context {
    set text(size: 7pt, fill: muted)
    [omotion #d.version · #d.study · #d.text.generated]
    h(1fr)
    [#L.page #counter(page).display("1 / 1", both: true)]
  },
)
#show heading.where(level: 1): it => block(above: 1.2em, below: 0.7em, width: 100%, stroke: (bottom: 1.2pt + line-c), inset: (bottom: 3pt), text(size: 13pt, it.body))
#show heading.where(level: 2): it => block(above: 1.1em, below: 0.6em, text(size: 10.5pt, it.body))
#set table(stroke: 0.5pt + line-c, inset: (x: 3pt, y: 2.5pt))
#show table.cell.where(y: 0): set text(weight: "bold")
#show figure.caption: set text(size: 7.5pt, fill: muted)
#let badge(kind, s, size: 7pt) = box(fill: badge-c.at(kind), inset: (x: 4pt, y: 2pt), radius: 6pt, baseline: 20%, text(fill: white, weight: "bold", size: size, s))

// ------------------------------------------------------------------ title
#grid(columns: (1fr, auto), align: (left + horizon, right + horizon),
  [#text(size: 17pt, weight: "bold", L.study_title) \ #text(size: 10pt, fill: muted, d.text.sub)],
  badge(if d.n_failed > 0 { "fail" } else { "pass" }, d.text.badge),
)
#line(length: 100%, stroke: 1.5pt + ink)

// ------------------------------------------------------------------ the sessions table
#heading(level: 1, L.study_sec_sessions)
#{
  set text(size: 7pt)
  // narrow columns: long header words ("repetitions") hyphenate instead of overflowing; data cells never
  // (an identifier like "S01-knee-flexion-0" must not get a hyphen of its own)
  show table.cell.where(y: 0): set text(hyphenate: true)
  let head = (L.study_col_input, L.study_col_subject, L.study_col_session, L.study_col_date, L.study_col_activity,
    L.study_col_status, L.study_col_calibration, L.study_col_axis, L.study_col_range, L.study_col_reps, L.study_col_rate)
  table(
    // proportional widths (headers wrap): `auto` columns would take their bold header's full width
    columns: (1.2fr, 0.95fr, 1.25fr, 1.15fr, 1.5fr, 0.9fr, 1.25fr, 0.75fr, 0.85fr, 0.9fr, 0.85fr),
    align: (x, y) => if x >= 8 { right } else { left },
    fill: (x, y) => if y == 0 { head-bg },
    table.header(repeat: true, ..head),
    ..d.rows.map(r => {
      let first = (r.input, dash(r.subject), dash(r.session), r.date, dash(r.activity),
        r.status + if r.up_to_date { " " + L.study_up_to_date } else { "" })
      if r.ok {
        (..first, badge(r.badge, r.verdict, size: 6pt), r.axis, r.range, r.reps, r.rate)
      } else {
        (..first.map(c => table.cell(fill: fail-bg, c)),
          table.cell(colspan: 5, fill: fail-bg, align: left, text(fill: badge-c.fail, r.reason)))
      }
    }).flatten(),
  )
}

// ------------------------------------------------------------------ per subject: the range of motion across sessions
#heading(level: 1, L.study_sec_trends)
#if d.trends.len() == 0 [#L.study_none_ok]
#for t in d.trends {
  block(breakable: false, {
    heading(level: 2, t.head)
    let svg = sys.inputs.at("fig-" + t.key, default: none)
    if svg != none {
      figure(image(bytes(svg), format: "svg", width: 100%, alt: t.alt), caption: t.caption)
    }
  })
  {
    set text(size: 7.5pt)
    table(
      columns: t.head_cells.len(),
      align: (x, y) => if x < 2 { left } else { right },
      fill: (x, y) => if y == 0 { head-bg },
      table.header(repeat: true, ..t.head_cells),
      ..t.rows.flatten(),
    )
  }
}
