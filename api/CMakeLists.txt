# citymesh_api: the contract shared by server, worker, CLI and tests (see README.md here).
# The JSON Schemas are embedded into the library so binaries validate without data files.
set(CITYMESH_API_SCHEMAS
  schemas/block.schema.json
  schemas/comparison.schema.json
  schemas/job_request.schema.json
  schemas/job_status.schema.json
  schemas/problem.schema.json
  schemas/report.schema.json)

add_citymesh_library(citymesh_api
  SOURCES block.cc comparison.cc schemas.cc problem.cc pipeline.cc http_client.cc sha256.cc
  DEPS absl::status absl::statusor absl::strings nlohmann_json::nlohmann_json Boost::headers
       OpenSSL::Crypto citymesh_valijson Eigen3::Eigen Threads::Threads)
citymesh_embed_files(citymesh_api FUNCTION citymesh::api::internal::EmbeddedSchemaFiles
  HEADER api/embedded_schemas.h BASE_DIR ${CMAKE_CURRENT_SOURCE_DIR}/schemas
  FILES ${CITYMESH_API_SCHEMAS})

add_citymesh_test(api block SOURCES block_test.cc DEPS citymesh_api)
add_citymesh_test(api comparison SOURCES comparison_test.cc DEPS citymesh_api)
add_citymesh_test(api schemas SOURCES schemas_test.cc DEPS citymesh_api)
add_citymesh_test(api problem SOURCES problem_test.cc DEPS citymesh_api)
add_citymesh_test(api pipeline SOURCES pipeline_test.cc DEPS citymesh_api)
add_citymesh_test(api sha256 SOURCES sha256_test.cc DEPS citymesh_api)
add_citymesh_test(api http_client SOURCES http_client_test.cc DEPS citymesh_api TIMEOUT 120)

# The npm tools (tools/package.json): OpenAPI lint and validation, ajv over every schema, the
# response validator's self-test. Skipped (exit 77) when tools/node_modules is not installed.
set(_node ${PROJECT_SOURCE_DIR}/tools/ctest-node.sh)
add_test(NAME api/openapi_redocly_lint COMMAND ${_node} redocly lint api/openapi.yaml)
add_test(NAME api/openapi_swagger_cli COMMAND ${_node} swagger-cli validate api/openapi.yaml)
set(_ajv_compile)
foreach(f ${CITYMESH_API_SCHEMAS})
  list(APPEND _ajv_compile -s api/${f})
endforeach()
add_test(NAME api/schemas_ajv_compile
  COMMAND ${_node} ajv compile --spec=draft7 -c ajv-formats ${_ajv_compile})
add_test(NAME api/schemas_ajv_instances
  COMMAND ${_node} sh -c "ajv test --spec=draft7 -c ajv-formats -s api/schemas/block.schema.json -d 'api/testdata/block_valid*.json' --valid && ajv test --spec=draft7 -c ajv-formats -s api/schemas/block.schema.json -d 'api/testdata/block_invalid_*.json' --invalid --errors=no")
add_test(NAME api/validate_responses COMMAND ${_node} node tools/validate-responses.test.mjs)
set_tests_properties(api/openapi_redocly_lint api/openapi_swagger_cli api/schemas_ajv_compile
  api/schemas_ajv_instances api/validate_responses
  PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 180 LABELS "api;node")
