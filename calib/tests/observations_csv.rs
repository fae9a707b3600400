//! The calibration observations CSV (`hpsg calib solve`), read with the `csv` crate:
//! what it accepts, and that every refusal names the file and the line.

use std::path::{Path, PathBuf};

use hpsg_calib::solve::{Observation, SolveError, read_observations};

fn write(dir: &tempfile::TempDir, name: &str, text: &str) -> PathBuf {
    let path = dir.path().join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn parse_error(path: &Path) -> (usize, String, String) {
    match read_observations(path) {
        Err(e @ SolveError::Parse { .. }) => {
            let text = e.to_string();
            let SolveError::Parse { line, message, .. } = e else { unreachable!() };
            (line.expect("a line number"), message, text)
        }
        other => panic!("expected a parse error, got {other:?}"),
    }
}

#[test]
fn accepts_comments_blank_lines_spaces_quotes_crlf_any_column_order_and_case() {
    let dir = tempfile::tempdir().unwrap();
    let text = "# observations, robot 1\r\n\
                \r\n\
                CAM_Z, cam_y ,cam_x,Base_X,base_y,base_z,note\r\n\
                3, 2, 1, 0.1, 0.2, 0.3,\"first, with a comma\"\r\n\
                # a comment between rows\r\n\
                \r\n\
                \"6\",5,4,0.4,0.5,0.6,\r\n";
    let obs = read_observations(&write(&dir, "obs.csv", text)).unwrap();
    assert_eq!(
        obs,
        [
            Observation::Points { base: [0.1, 0.2, 0.3], camera: [1.0, 2.0, 3.0] },
            Observation::Points { base: [0.4, 0.5, 0.6], camera: [4.0, 5.0, 6.0] },
        ]
    );
    let px = "base_x,base_y,base_z,u,v,depth_m\n1,2,3,320.5,240.25,0.75\n";
    let obs = read_observations(&write(&dir, "px.csv", px)).unwrap();
    assert_eq!(obs, [Observation::Pixel { base: [1.0, 2.0, 3.0], u: 320.5, v: 240.25, depth_m: 0.75 }]);
}

#[test]
fn a_non_number_names_file_line_column_and_cell() {
    let dir = tempfile::tempdir().unwrap();
    let path =
        write(&dir, "nan.csv", "# header next\nbase_x,base_y,base_z,cam_x,cam_y,cam_z\n1,2,3,4,5,6\n1,2,3,4,five,6\n");
    let (line, message, text) = parse_error(&path);
    assert_eq!(line, 4);
    assert_eq!(message, "\"five\" is not a number (column cam_y)");
    assert!(text.starts_with(&path.display().to_string()) && text.contains("nan.csv:4: "), "{text}");
}

#[test]
fn short_rows_empty_cells_and_bad_headers_are_refused_with_their_line() {
    let dir = tempfile::tempdir().unwrap();
    let header = "base_x,base_y,base_z,cam_x,cam_y,cam_z\n";
    let short = write(&dir, "short.csv", &format!("{header}1,2,3,4,5,6\n1,2,3,4,5\n"));
    assert_eq!(parse_error(&short).0, 3);
    assert_eq!(parse_error(&short).1, "5 fields, the header has 6");
    let empty_cell = write(&dir, "empty.csv", &format!("{header}1,2,3,4,,6\n"));
    assert_eq!(parse_error(&empty_cell).0, 2);
    assert_eq!(parse_error(&empty_cell).1, "cam_y is empty");
    let empty_base = write(&dir, "empty_base.csv", &format!("{header}1,,3,4,5,6\n"));
    assert_eq!(parse_error(&empty_base).1, "\"\" is not a number (column base_y)");
    let both = write(&dir, "both.csv", "# c\nbase_x,base_y,base_z,cam_x,cam_y,cam_z,u,v,depth_m\n");
    assert_eq!(parse_error(&both).0, 2);
    assert!(parse_error(&both).1.contains("not both"));
    let none = write(&dir, "none.csv", "base_x,base_y,base_z,u,v\n");
    assert!(parse_error(&none).1.starts_with("header needs either"));
    let nothing = write(&dir, "nothing.csv", "");
    assert_eq!(parse_error(&nothing), (1, "empty file: expected a header line".into(), parse_error(&nothing).2));
    // Comment and blank lines before the bad row still count (csv's own positions point
    // at the first skipped line; the reader corrects that).
    let late = write(&dir, "late.csv", &format!("# c\n\n{header}1,2,3,4,5,6\n# c\n\r\n# c\n1,2,3,4,x,6\n"));
    assert_eq!(parse_error(&late).0, 8);
    let late_short = write(&dir, "late_short.csv", &format!("{header}# c\n\n1,2,3\n"));
    assert_eq!(parse_error(&late_short), (4, "3 fields, the header has 6".into(), parse_error(&late_short).2));
    let only_comments = write(&dir, "comments.csv", "# nothing here\n");
    assert!(parse_error(&only_comments).1.starts_with("empty file"));
}

#[test]
fn a_header_without_rows_is_no_observations() {
    let dir = tempfile::tempdir().unwrap();
    assert_eq!(read_observations(&write(&dir, "h.csv", "base_x,base_y,base_z,u,v,depth_m\n")).unwrap(), []);
}
